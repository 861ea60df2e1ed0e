"""One PID that is P, PI, PD or PID by its gains: the math every PID loop of the stack uses
(the rocket's roll loop, ``roll.py``), and ``LAW``, a single PID from one measured state to
one actuator for any vehicle.

C-style, as it would be ported to the flight computer: the state is one record, the gains and
limits another, and ``pid_step`` is a pure function of them, the reference, the measurement and
``dt``. It reads no clock, touches no I/O and keeps nothing between calls that the caller does
not hold.

Transfer function (MATLAB parallel form ``pid(Kp, Ki, Kd, Tf)``)::

    C(s) = Kp + Ki / s + Kd s / (Tf s + 1)

Discretisation: backward Euler, ``s = (1 - z^-1) / dt``, for both dynamic terms::

    I_k = I_{k-1} + Ki e_k dt
    D_k = (Tf D_{k-1} + Kd (e_k - e_{k-1})) / (Tf + dt)

With ``Tf = 0`` the derivative is the plain backward difference. The thesis's code computed
``(Kd / Tf) de/dt``, which is not this filter (SPEC section 4); ``form="thesis"`` reproduces
that defect on purpose, to show what it did to the thesis's PID.

Output saturation is applied here, in controller units, so the anti-windup rule sees exactly
the limit that was applied:

- ``none``: integrate always (the thesis's loop; shows windup);
- ``clamp``: the integral term is held within the output limit;
- ``conditional`` (default): while the output is saturated, the integrator may only move
  back towards the unsaturated range (PX4's rule), and it is also clamped.

A non-finite measurement, reference or dt returns the state unchanged and a zero output with
``valid = False``; it never reaches the integrator or the output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, NamedTuple

import msgspec

from bridge.wire.contract import Message, doc
from bridge.wire.scenario import check
from bridge.wire.units import unit_of
from bridge.wire.vehicle import reference_at
from flightsw.core import Law, check_reference_over

ANTI_WINDUP_MODES = ("none", "clamp", "conditional")


class PidGains(NamedTuple):
    kp: float
    ki: float = 0.0
    kd: float = 0.0
    tf: float = 0.0  # derivative filter time constant [s]
    form: str = "parallel"  # "parallel": Kd s/(Tf s + 1); "thesis": (Kd/Tf) de/dt, the defect


class PidLimits(NamedTuple):
    output_limit: float  # |u| <= output_limit, controller units
    anti_windup: str = "conditional"


class PidState(NamedTuple):
    integrator: float = 0.0  # the integral term I (already multiplied by Ki)
    derivative: float = 0.0  # the filtered derivative term D
    prev_error: float = 0.0
    output: float = 0.0  # last saturated output
    started: bool = False  # False until the first valid step (no derivative kick)


class PidInfo(NamedTuple):
    error: float
    p: float
    i: float
    d: float
    output_raw: float
    output: float
    saturated: bool
    valid: bool


def saturate(u: float, limit: float) -> float:
    return limit if u > limit else -limit if u < -limit else u


def pid_step(
    gains: PidGains,
    limits: PidLimits,
    state: PidState,
    reference: float,
    measurement: float,
    dt: float,
) -> tuple[PidState, PidInfo]:
    error = reference - measurement
    if not (math.isfinite(error) and math.isfinite(dt) and dt > 0.0):
        return state, PidInfo(error, 0.0, 0.0, 0.0, 0.0, 0.0, False, False)

    p = gains.kp * error
    if not state.started:
        d = 0.0
    elif gains.form == "thesis":
        d = gains.kd / gains.tf * (error - state.prev_error) / dt
    else:
        d = (gains.tf * state.derivative + gains.kd * (error - state.prev_error)) / (gains.tf + dt)
    lim = limits.output_limit
    i_new = state.integrator + gains.ki * error * dt
    mode = limits.anti_windup
    if mode != "none":
        i_new = saturate(i_new, lim)
    if mode == "conditional":
        u_try = p + i_new + d
        growing_into_limit = (u_try > lim and i_new > state.integrator) or (
            u_try < -lim and i_new < state.integrator
        )
        if growing_into_limit:
            i_new = state.integrator  # saturated: the integrator may only shrink
    if not math.isfinite(i_new):
        i_new = state.integrator
    u_raw = p + i_new + d
    u = saturate(u_raw, lim)
    new_state = PidState(i_new, d, error, u, True)
    return new_state, PidInfo(error, p, i_new, d, u_raw, u, u != u_raw, True)


def retune(old: PidGains, new: PidGains, limits: PidLimits, state: PidState) -> PidState:
    """The state with which ``new`` gains give the same output as ``old`` did on the last
    step: a bumpless gain change. The integrator takes up the change of the P term (at the
    last error) and of the D term; the derivative filter's state is rescaled to the new Kd.
    Applied at every change of a scheduled gain, this is the velocity form of the PI, the
    usual way to schedule gains without kicks.

    A state that has not run yet needs nothing. A saturated output stays saturated: the
    integrator is clamped to the output limit as ``pid_step`` would clamp it (except with
    ``anti_windup = "none"``).
    """
    if not state.started or old == new:
        return state
    e = state.prev_error
    d_new = state.derivative * (new.kd / old.kd) if old.kd else 0.0
    i_new = state.integrator + (old.kp - new.kp) * e + (state.derivative - d_new)
    if limits.anti_windup != "none":
        i_new = saturate(i_new, limits.output_limit)
    if not math.isfinite(i_new):
        return state
    return state._replace(integrator=i_new, derivative=d_new)


class GainSchedule(NamedTuple):
    """PI gains over dynamic pressure: at ``qbar_pa[i]`` the gains are ``kp[i]``, ``ki[i]``.

    The roll plant's gain over its time constant grows with qbar (control moment) and falls
    with the roll inertia, so a design that keeps the closed loop the same needs gains that go
    as ``1 / qbar``: between points the gains are interpolated on log-log axes, exact for such
    a power law (a straight line in qbar would be wrong by a factor of 2 between 194 Pa and
    2,561 Pa). Beyond the ends they are held; a non-finite or non-positive qbar takes the
    lowest point's gains."""

    qbar_pa: tuple[float, ...]  # increasing, positive
    kp: tuple[float, ...]
    ki: tuple[float, ...]


def scheduled_gains(schedule: GainSchedule, qbar_pa: float) -> tuple[float, float]:
    """(Kp, Ki) at a dynamic pressure."""
    qs = schedule.qbar_pa
    if not (qbar_pa > qs[0]):  # also NaN
        return schedule.kp[0], schedule.ki[0]
    n = len(qs)
    if qbar_pa >= qs[n - 1]:
        return schedule.kp[n - 1], schedule.ki[n - 1]
    i = 0
    while qs[i + 1] < qbar_pa:
        i += 1
    f = math.log(qbar_pa / qs[i]) / math.log(qs[i + 1] / qs[i])
    return _log_lerp(schedule.kp[i], schedule.kp[i + 1], f), \
        _log_lerp(schedule.ki[i], schedule.ki[i + 1], f)


def _log_lerp(a: float, b: float, f: float) -> float:
    if a > 0.0 and b > 0.0:
        return a * (b / a) ** f
    return a + (b - a) * f  # a zero gain: no logarithm, a straight line


# --- the law: one PID on one measured state, for any vehicle ------------------------------------

@dataclass(frozen=True)
class PidController:
    """``[controller]`` of the single-loop PID: one measured state to one actuator."""

    law: str
    measure: str  # the sample field it controls (SI units)
    kp: float
    ki: float = 0.0
    kd: float = 0.0
    tf: float = 0.0  # derivative filter time constant [s]
    reference: float = 0.0  # the set point, in the measurement's unit
    sign: int = 1  # command = sign * PID output
    output: int = 0  # which actuator it drives (the others stay at 0)
    stale_periods: int = 3
    max_valid: float = 0.0  # failsafe on a measurement beyond this; 0: none
    output_rate_limit: float = 0.0  # command slew limit [unit/s]; 0: none
    limit: float = 0.0  # |command| limit, the actuator's unit (0: the actuator's own)
    reference_over: str = ""  # a sample field the vehicle's reference programme runs over
    #                           (its component for ``measure``); "": ``reference`` is fixed


class PidControlInfo(Message, frozen=True):
    """What the single-loop PID computed in one step."""

    seq: Annotated[int, doc("control step counter")]
    sample_seq: Annotated[int, doc("seq of the sample this step answered")]
    t_ns: Annotated[int, doc("simulated time of that sample [ns]")]
    reference: float
    measurement: float
    error: float
    p: float
    i: float
    d: float
    output_raw: Annotated[float, doc("command before saturation, the actuator's unit")]
    outputs: Annotated[tuple[float, ...], doc("commands sent, one per actuator")]
    saturated: bool
    failsafe: str


class PidConfig(NamedTuple):
    law: Any
    measure: str
    unit: str
    gains: PidGains
    limits: PidLimits
    reference: float
    sign: int
    output: int
    n_outputs: int
    control_period_ns: int
    nominal_dt_s: float
    stale_periods: int
    max_valid: tuple[float, ...]
    output_rate: float
    ref_points: tuple = ()  # (value, (reference,)) of the programme; (): fixed
    reference_over: str = ""


class PidLoopState(NamedTuple):
    pid: PidState = PidState()
    reference: float = math.nan  # the last step's (a programme's); NaN: the fixed one
    last_t_ns: int = -1
    steps: int = 0
    invalid_samples: int = 0
    stale_periods: int = 0
    failsafe: str = ""
    outputs: tuple[float, ...] = ()


class PidLaw(Law):
    name = "pid"
    description = "one PID on one measured state, Kp + Ki/s + Kd s/(Tf s + 1)"
    controller = PidController
    info_type = PidControlInfo
    vehicles = ()

    def validate(self, sc, section: PidController, where: str) -> None:
        spec = sc.vehicle_spec
        names = [f.name for f in msgspec.structs.fields(spec.sample)]
        check(sc, section.measure in names and section.measure not in ("seq", "t_ns"),
              f"{where} measure", f"must be a field of the vehicle's sample "
              f"({', '.join(n for n in names if n not in ('seq', 't_ns'))}), "
              f"got {section.measure!r}")
        for g in ("kp", "ki", "kd", "tf"):
            check(sc, getattr(section, g) >= 0, f"{where} {g}", "must not be negative")
        check(sc, section.sign in (-1, 1), f"{where} sign", "must be +1 or -1")
        n = len(spec.actuators(sc))
        check(sc, 0 <= section.output < n, f"{where} output",
              f"must name one of the {n} actuators (0..{n - 1})")
        check(sc, section.stale_periods >= 1, f"{where} stale_periods", "must be at least 1")
        check(sc, section.max_valid >= 0, f"{where} max_valid", "must not be negative")
        check(sc, section.limit >= 0, f"{where} limit", "must not be negative")
        check_reference_over(sc, section, where)
        check(sc, not section.reference_over or section.measure in spec.states,
              f"{where} measure", f"a reference programme gives {spec.kind}'s states "
              f"({', '.join(spec.states)}), got {section.measure!r}")

    def configure(self, sc, section: PidController | None = None, preset: str | None = None,
                  anti_windup: str = "conditional", **unknown) -> PidConfig:
        if preset is not None:
            raise ValueError(f"the pid law has no presets (got --controller {preset})")
        if unknown:
            raise ValueError(f"the pid law takes no {', '.join(sorted(unknown))}")
        if anti_windup not in ANTI_WINDUP_MODES:
            raise ValueError(f"anti-windup must be one of {ANTI_WINDUP_MODES}")
        c = section or sc.controller
        acts = sc.vehicle_spec.actuators(sc)
        period = sc.timing.control_period_ns
        return PidConfig(
            law=self, measure=c.measure, unit=unit_of(c.measure),
            gains=PidGains(c.kp, c.ki, c.kd, c.tf),
            limits=PidLimits(c.limit or acts[c.output].limit, anti_windup),
            reference=c.reference,
            sign=c.sign, output=c.output, n_outputs=len(acts), control_period_ns=period,
            nominal_dt_s=period * 1e-9, stale_periods=c.stale_periods,
            max_valid=(c.max_valid,), output_rate=c.output_rate_limit,
            ref_points=_programme(sc, c), reference_over=c.reference_over)

    def initial_state(self, cfg: PidConfig) -> PidLoopState:
        return PidLoopState(outputs=(0.0,) * cfg.n_outputs)

    def measure(self, cfg: PidConfig, sample) -> tuple[float]:
        return (getattr(sample, cfg.measure),)

    def sensor_names(self, cfg: PidConfig):
        return ((cfg.measure, cfg.unit),)

    def step(self, cfg: PidConfig, state: PidLoopState, sample, y, dt: float):
        ref = reference_at(cfg.ref_points, getattr(sample, cfg.reference_over))[0] \
            if cfg.ref_points else cfg.reference
        pid, info = pid_step(cfg.gains, cfg.limits, state.pid, ref, y[0], dt)
        out = [0.0] * cfg.n_outputs
        out[cfg.output] = cfg.sign * info.output
        return state._replace(pid=pid, reference=ref), tuple(out), (info, ref)

    def resume(self, cfg, state: PidLoopState) -> PidLoopState:
        return state._replace(pid=state.pid._replace(started=False))

    def info(self, cfg: PidConfig, state: PidLoopState, t_ns, sample_seq, y, detail, outputs,
             failsafe: str = "") -> PidControlInfo:
        m = y[0] if y is not None else math.nan
        if detail is None:
            p = d = 0.0
            i, err, raw, sat = state.pid.integrator, math.nan, outputs[cfg.output], False
            ref = cfg.reference if math.isnan(state.reference) else state.reference
        else:
            detail, ref = detail
            p, i, d, err = detail.p, detail.i, detail.d, detail.error
            raw, sat = cfg.sign * detail.output_raw, detail.saturated
        return PidControlInfo(seq=state.steps, sample_seq=sample_seq, t_ns=t_ns,
                              reference=ref, measurement=m, error=err, p=p, i=i,
                              d=d, output_raw=raw, outputs=tuple(outputs), saturated=sat,
                              failsafe=(failsafe or state.failsafe) if detail is None else "")

    def commands_of(self, info: PidControlInfo) -> tuple[float, ...]:
        return info.outputs

    def params(self, cfg: PidConfig) -> tuple:
        from flightsw.params import Param

        return (Param("PID_KP", 0.0, 1e6, lambda k, s: k.gains.kp),
                Param("PID_KI", 0.0, 1e6, lambda k, s: k.gains.ki),
                Param("PID_KD", 0.0, 1e6, lambda k, s: k.gains.kd),
                Param("PID_TF", 0.0, 10.0, lambda k, s: k.gains.tf),
                Param("PID_REF", -1e6, 1e6, lambda k, s: k.reference),
                Param("PID_STALE_PER", 1.0, 1000.0, lambda k, s: float(k.stale_periods),
                      integer=True))

    def apply_param(self, cfg: PidConfig, state: PidLoopState, name: str, value: float):
        gain = {"PID_KP": "kp", "PID_KI": "ki", "PID_KD": "kd", "PID_TF": "tf"}.get(name)
        if gain is not None:  # bumpless: the integrator takes up the change
            new = cfg.gains._replace(**{gain: value})
            return cfg._replace(gains=new), state._replace(
                pid=retune(cfg.gains, new, cfg.limits, state.pid))
        if name == "PID_REF":
            return cfg._replace(reference=value), state
        if name == "PID_STALE_PER":
            return cfg._replace(stale_periods=int(value)), state
        raise KeyError(name)


LAW = PidLaw()


def _programme(sc, c: PidController) -> tuple:
    if not c.reference_over:
        return ()
    spec = sc.vehicle_spec
    i = spec.states.index(c.measure)
    return tuple((float(v), (float(x[i]),)) for v, x in spec.reference_points(sc))
