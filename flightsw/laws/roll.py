"""The rocket's roll-rate loop of the thesis: one PID on the gyro's roll rate, fins out.

``[controller]`` names a preset of the thesis's gains (``_roll_presets``), each gain
overridable, and optionally a gain schedule over the pitot's dynamic pressure. Per period
(``flightsw.core`` around it): the gyro axis and unit to the body roll rate (the only place),
the schedule's gains (bumpless), the PID with saturation to the deflection limit and
anti-windup (``pid.pid_step``), the sign correction and output scale (the only place), one
command for every fin. ``--fin-deg`` with the ``open-loop`` preset holds the fins at a fixed
deflection instead, for step responses.

Parameters (MAVLink, all REAL32; the group prefix ``RR_``, roll rate, as PX4's ``FW_RR_*``):

=================  ===============================================  ==================
name               what                                             range
=================  ===============================================  ==================
``RR_KP``          proportional gain (controller units per rad/s)   0 .. 1000
``RR_KI``          integral gain                                    0 .. 1000
``RR_KD``          derivative gain                                  0 .. 1000
``RR_TF``          derivative filter time constant [s]              0 .. 10
``RR_REF_RAD_S``   roll-rate set point [rad/s]                      -50 .. 50
``RR_OUT_LIM_DEG`` fin command limit [deg]                          0.1 .. the fins' own
``RR_SLEW_DEG_S``  fin command slew limit [deg/s], 0 none           0, or 1 .. 100000
``RR_STALE_PER``   control periods without a gyro sample before     1 .. 1000
                   the failsafe
``RR_MAX_RAD_S``   largest valid gyro reading [rad/s]               0.1 .. 1000
=================  ===============================================  ==================

A gain change goes through ``pid.retune``, so the fin command does not jump when a gain does.
A gain-scheduled preset flies ``LoopState.gains`` (the schedule's Kp and Ki at the last step),
so that is what its gains read as, and what a Kd or Tf set changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, NamedTuple

from bridge.wire.contract import Message, doc
from bridge.wire.scenario import check
from bridge.wire.units import AXES, RATE_UNITS, axis_in_si
from flightsw.core import Law
from flightsw.laws._roll_presets import (
    KSP_UNIT_RAD,
    OPEN_LOOP,
    PRESETS,
    SCHEDULE_QBAR_PA,
    Preset,
    UnknownPreset,
    get,
)
from flightsw.laws.pid import (
    ANTI_WINDUP_MODES,
    GainSchedule,
    PidGains,
    PidLimits,
    PidState,
    pid_step,
    retune,
    scheduled_gains,
)
from flightsw.params import Param

__all__ = ["KSP_UNIT_RAD", "OPEN_LOOP", "PRESETS", "SCHEDULE_QBAR_PA", "Preset",
           "UnknownPreset", "get", "LAW"]


@dataclass(frozen=True)
class RollController:
    """``[controller]`` of the roll law."""

    law: str
    preset: str  # name of a preset of the thesis's gains (``_roll_presets``)
    reference_rad_s: float  # roll-rate set point
    sign: int  # sign correction applied to the controller output (-1 on the thesis vehicles)
    max_deflection_deg: float  # output saturation
    gyro_unit: str = "rad/s"  # what the flight software believes its gyro reports
    gyro_roll_axis: str = "+x"  # the sensor axis (and sign) that reads the body roll rate
    stale_periods: int = 3  # failsafe after this many control periods without a gyro sample
    max_valid_rate_rad_s: float = 30.0  # failsafe on a reading beyond this
    output_rate_limit_deg_s: float = 0.0  # fin command slew limit; 0: none
    kp: float | None = None  # gains: the preset's unless given here (Kp or Ki here: fixed
    #                          gains, a scheduled preset's schedule not flown)
    ki: float | None = None
    kd: float | None = None
    tf: float | None = None
    # a gain schedule (all three lists, the same length, qbar increasing): Kp and Ki over the
    # pitot's dynamic pressure, in place of the preset's gains or schedule
    schedule_qbar_pa: list[float] = ()
    schedule_kp: list[float] = ()
    schedule_ki: list[float] = ()


class ControlInfo(Message, frozen=True):
    """What the roll loop computed in one step (ArduPilot's AP_PIDInfo, in spirit)."""

    seq: Annotated[int, doc("control step counter")]
    sample_seq: Annotated[int, doc("seq of the IMU sample this step answered")]
    t_ns: Annotated[int, doc("simulated time of that sample [ns]")]
    reference_rad_s: float
    measurement_rad_s: float
    error_rad_s: float
    p: Annotated[float, doc("proportional term, controller units")]
    i: Annotated[float, doc("integral term, controller units")]
    d: Annotated[float, doc("derivative term, controller units")]
    output_raw_rad: Annotated[float, doc("fin command before saturation [rad]")]
    output_rad: Annotated[float, doc("fin command sent [rad]")]
    saturated: Annotated[bool, doc("true when the command was limited")]
    failsafe: Annotated[str, doc("why the fins are held neutral; empty in normal control")]


class LoopConfig(NamedTuple):
    law: Any  # LAW
    controller: str  # the preset's name
    gyro_axis: int  # index of the gyro axis that reads the body roll rate
    gyro_scale: float  # its sign times the unit conversion to rad/s
    gains: PidGains
    limits: PidLimits
    sign: int  # sign correction: fin = sign * u * output_scale_rad
    output_scale_rad: float
    reference_rad_s: float
    control_period_ns: int
    nominal_dt_s: float
    stale_periods: int  # failsafe after this many periods without a new gyro sample
    max_valid: tuple[float, ...]  # failsafe on a reading beyond this (a saturated gyro)
    output_rate: float  # fin command slew limit, rad/s; 0: none
    n_fins: int
    fin_limit_deg: float  # the fins' own travel: the most RR_OUT_LIM_DEG may be
    fixed_fin_rad: float | None = None  # open loop: this deflection, whatever the gyro says
    schedule: GainSchedule | None = None  # Kp, Ki over the pitot's dynamic pressure
    fixed_fin_from_ns: int = 0  # open loop: neutral before this time, fixed_fin_rad from it

    @property
    def max_valid_rate_rad_s(self) -> float:
        return self.max_valid[0]

    @property
    def output_rate_rad_s(self) -> float:
        return self.output_rate


class LoopState(NamedTuple):
    pid: PidState = PidState()
    last_t_ns: int = -1  # time of the last sample used, -1 before the first (or after a failsafe)
    steps: int = 0
    invalid_samples: int = 0
    stale_periods: int = 0  # control periods in a row without a new sample
    failsafe: str = ""  # why the fins are held neutral; "" in normal control
    outputs: tuple[float, ...] = ()  # last commands sent, one per fin
    gains: PidGains | None = None  # the gains in force when scheduled (None: cfg.gains)

    @property
    def fin_rad(self) -> float:
        return self.outputs[0] if self.outputs else 0.0


def gains_in_force(cfg: LoopConfig, state: LoopState) -> PidGains:
    """The gains the loop flies: the schedule's of the last step, else the configuration's."""
    return state.gains or cfg.gains


def roll_rate_of(cfg: LoopConfig, sample) -> float:
    """The body roll rate [rad/s] in a sample, from the gyro's own axes and unit."""
    return sample.gyro[cfg.gyro_axis] * cfg.gyro_scale


class RollLaw(Law):
    name = "roll"
    description = "the thesis's roll-rate PID: gyro roll rate in, fin deflection out"
    controller = RollController
    info_type = ControlInfo
    vehicles = ("rocket",)

    def validate(self, sc, section: RollController, where: str) -> None:
        _validate(sc, where, section)

    def configure(self, sc, section: RollController | None = None, preset: str | None = None,
                  anti_windup: str = "conditional", fin_deg: float | None = None,
                  step_at_s: float | None = None, **unknown) -> LoopConfig:
        """``fin_deg`` (open-loop preset only) holds the fins at a fixed deflection, for step
        responses; from ``step_at_s`` on if given (neutral before it), so a disturbance can
        be told from the fins' effect."""
        if unknown:
            raise ValueError(f"the roll law takes no {', '.join(sorted(unknown))}")
        c = section or sc.controller
        name = preset or c.preset
        p = get(name)
        g = _gains(c, p.gains)
        if g.form == "thesis" and g.tf <= 0:
            raise ValueError(f"controller '{name}': the thesis's derivative (Kd/Tf) de/dt "
                             f"needs tf > 0, got {g.tf}")
        if fin_deg is not None and name != OPEN_LOOP:
            raise ValueError(f"a fixed fin deflection goes with --controller {OPEN_LOOP}, "
                             f"not {name}")
        if step_at_s is not None and (fin_deg is None or not 0 <= step_at_s < math.inf):
            raise ValueError(f"a step time goes with a fixed fin deflection (--fin-deg) and is "
                             f"a time >= 0 s, got {step_at_s}")
        if anti_windup not in ANTI_WINDUP_MODES:
            raise ValueError(f"anti-windup must be one of {ANTI_WINDUP_MODES}, "
                             f"got {anti_windup!r}")
        limit_rad = math.radians(min(c.max_deflection_deg, sc.fins.max_deflection_deg))
        period_ns = sc.timing.control_period_ns
        gyro_axis, gyro_scale = axis_in_si(c.gyro_roll_axis, c.gyro_unit)
        return LoopConfig(
            law=self, controller=name, gyro_axis=gyro_axis, gyro_scale=gyro_scale, gains=g,
            limits=PidLimits(output_limit=limit_rad / p.output_scale_rad,
                             anti_windup=anti_windup),
            sign=c.sign, output_scale_rad=p.output_scale_rad,
            reference_rad_s=c.reference_rad_s, control_period_ns=period_ns,
            nominal_dt_s=period_ns * 1e-9, stale_periods=c.stale_periods,
            max_valid=(c.max_valid_rate_rad_s,),
            output_rate=math.radians(c.output_rate_limit_deg_s), n_fins=sc.fins.count,
            fin_limit_deg=sc.fins.max_deflection_deg,
            fixed_fin_rad=None if fin_deg is None else
            max(-limit_rad, min(limit_rad, math.radians(fin_deg))),
            schedule=_schedule(c, name, p.schedule),
            fixed_fin_from_ns=0 if step_at_s is None else round(step_at_s * 1e9),
        )

    def initial_state(self, cfg: LoopConfig) -> LoopState:
        return LoopState(outputs=(0.0,) * cfg.n_fins)

    def measure(self, cfg: LoopConfig, sample) -> tuple[float]:
        return (roll_rate_of(cfg, sample),)

    def sensor_names(self, cfg):
        return (("gyro", "rad/s"),)

    def output_noun(self, cfg) -> str:
        return "fins"

    def step(self, cfg: LoopConfig, state: LoopState, sample, y, dt: float):
        gains = gains_in_force(cfg, state)
        if cfg.schedule is not None:
            kp, ki = scheduled_gains(cfg.schedule, sample.diff_pressure_pa)
            new = gains._replace(kp=kp, ki=ki)
            if new != gains:  # bumpless: the integrator takes up the change of the P term
                state = state._replace(pid=retune(gains, new, cfg.limits, state.pid))
                gains = new
        pid, info = pid_step(gains, cfg.limits, state.pid, cfg.reference_rad_s, y[0], dt)
        if cfg.fixed_fin_rad is not None:
            fin = cfg.fixed_fin_rad if sample.t_ns >= cfg.fixed_fin_from_ns else 0.0
        else:
            fin = cfg.sign * info.output * cfg.output_scale_rad
        state = state._replace(pid=pid, gains=None if cfg.schedule is None else gains)
        return state, (fin,) * cfg.n_fins, info

    def resume(self, cfg, state: LoopState) -> LoopState:
        # the integrator keeps its value; the derivative restarts from zero
        return state._replace(pid=state.pid._replace(started=False))

    def slews(self, cfg: LoopConfig) -> bool:
        return cfg.fixed_fin_rad is None

    def info(self, cfg: LoopConfig, state: LoopState, t_ns, sample_seq, y, detail, outputs,
             failsafe: str = "") -> ControlInfo:
        scale = cfg.sign * cfg.output_scale_rad
        fin = outputs[0]
        measurement = y[0] if y is not None else math.nan
        if detail is None:  # the controller did not run this period
            p = d = 0.0
            error, raw, saturated = math.nan, fin, False
            i = state.pid.integrator
        else:
            p, i, d, error = detail.p, detail.i, detail.d, detail.error
            raw, saturated = detail.output_raw * scale, detail.saturated
        return ControlInfo(
            seq=state.steps, sample_seq=sample_seq, t_ns=t_ns,
            reference_rad_s=cfg.reference_rad_s, measurement_rad_s=measurement,
            error_rad_s=error, p=p, i=i, d=d, output_raw_rad=raw, output_rad=fin,
            saturated=saturated,
            failsafe=(failsafe or state.failsafe) if detail is None else "",
        )

    def commands_of(self, info: ControlInfo) -> tuple[float, ...]:
        return (info.output_rad,)

    def attitude(self, cfg, info: ControlInfo, prev, dt: float):
        """The roll angle is the integral of the measured rate; no sample, or a bad one,
        holds the estimate. Pitch and yaw are not known."""
        m = info.measurement_rad_s
        if not math.isfinite(m):
            return prev
        return (math.remainder(prev[0] + m * dt, math.tau), 0.0, 0.0, m, 0.0, 0.0)

    def override(self, cfg: LoopConfig, name: str, value: float) -> LoopConfig:
        if name not in ("kp", "ki", "kd", "tf"):
            return super().override(cfg, name, value)
        # a Kp or Ki given flies fixed gains, as in [controller]: a schedule would ignore it
        schedule = None if name in ("kp", "ki") else cfg.schedule
        return cfg._replace(gains=cfg.gains._replace(**{name: value}), schedule=schedule)

    # --- parameters ---------------------------------------------------------------------------

    def params(self, cfg: LoopConfig) -> tuple[Param, ...]:
        """The parameter list, in ``param_index`` order. The command limit is bounded by the
        fins' own travel. A slew limit below 1 deg/s would hold the fins wherever they are,
        so it is off (0) or at least that."""
        return (
            Param("RR_KP", 0.0, 1000.0, lambda k, s: gains_in_force(k, s).kp),
            Param("RR_KI", 0.0, 1000.0, lambda k, s: gains_in_force(k, s).ki),
            Param("RR_KD", 0.0, 1000.0, lambda k, s: gains_in_force(k, s).kd),
            Param("RR_TF", 0.0, 10.0, lambda k, s: gains_in_force(k, s).tf),
            Param("RR_REF_RAD_S", -50.0, 50.0, lambda k, s: k.reference_rad_s),
            Param("RR_OUT_LIM_DEG", 0.1, cfg.fin_limit_deg,
                  lambda k, s: math.degrees(k.limits.output_limit * k.output_scale_rad)),
            Param("RR_SLEW_DEG_S", 1.0, 100_000.0, lambda k, s: math.degrees(k.output_rate),
                  zero_off=True),
            Param("RR_STALE_PER", 1.0, 1000.0, lambda k, s: float(k.stale_periods),
                  integer=True),
            Param("RR_MAX_RAD_S", 0.1, 1000.0, lambda k, s: k.max_valid[0]),
        )

    def apply_param(self, cfg: LoopConfig, state: LoopState, name: str, value: float):
        """Gains change bumplessly: the integrator takes up the change (``pid.retune``),
        from the gains in force. A scheduled preset keeps those in the state, and the loop
        flies them, so a Kd or Tf set goes there as well as into the configuration."""
        gain = {"RR_KP": "kp", "RR_KI": "ki", "RR_KD": "kd", "RR_TF": "tf"}.get(name)
        if gain is not None:
            old = gains_in_force(cfg, state)
            new = old._replace(**{gain: value})
            state = state._replace(pid=retune(old, new, cfg.limits, state.pid),
                                   gains=None if state.gains is None else new)
            return cfg._replace(gains=cfg.gains._replace(**{gain: value})), state
        if name == "RR_REF_RAD_S":
            return cfg._replace(reference_rad_s=value), state
        if name == "RR_OUT_LIM_DEG":
            limit = math.radians(value) / cfg.output_scale_rad
            return cfg._replace(limits=cfg.limits._replace(output_limit=limit)), state
        if name == "RR_SLEW_DEG_S":
            return cfg._replace(output_rate=math.radians(value)), state
        if name == "RR_STALE_PER":
            return cfg._replace(stale_periods=int(value)), state
        if name == "RR_MAX_RAD_S":
            return cfg._replace(max_valid=(value,)), state
        raise KeyError(name)

    def refuse_param(self, cfg: LoopConfig, name: str, value: float) -> tuple[str, str]:
        head = f"PARAM_SET refused {name}"
        if name in ("RR_KP", "RR_KI") and cfg.schedule is not None:
            return f"{name} follows the gain schedule", f"{head}: set by the schedule"
        if name == "RR_TF" and cfg.gains.form == "thesis" and value <= 0:
            return "RR_TF must be > 0 for the thesis PID", f"{head}: must be > 0 (thesis)"
        return "", ""


LAW = RollLaw()


def _schedule(c: RollController, name: str, preset: GainSchedule | None) -> GainSchedule | None:
    """The scenario's [controller] schedule if it gives one, else the preset's; none when
    [controller] gives Kp or Ki (fixed gains, whatever the preset schedules)."""
    if not c.schedule_qbar_pa:
        return None if c.kp is not None or c.ki is not None else preset
    if name == OPEN_LOOP:
        raise ValueError("a gain schedule needs a controller, not open-loop")
    return GainSchedule(tuple(c.schedule_qbar_pa), tuple(c.schedule_kp), tuple(c.schedule_ki))


def _gains(c: RollController, preset: PidGains) -> PidGains:
    """The preset's gains, with any the scenario's [controller] section sets instead."""
    return preset._replace(**{k: v for k, v in (("kp", c.kp), ("ki", c.ki), ("kd", c.kd),
                                                ("tf", c.tf)) if v is not None})


def _validate(sc, where: str, c: RollController) -> None:
    qs = list(c.schedule_qbar_pa)
    if qs or c.schedule_kp or c.schedule_ki:
        check(sc, len(qs) >= 2 and len(c.schedule_kp) == len(qs) == len(c.schedule_ki),
              f"{where} schedule_qbar_pa", "schedule_qbar_pa, schedule_kp and schedule_ki "
              "must be given together, of the same length, two points or more")
        check(sc, qs[0] > 0 and all(b > a for a, b in zip(qs, qs[1:], strict=False)),
              f"{where} schedule_qbar_pa", "must be positive and increasing")
        check(sc, all(g >= 0 for g in (*c.schedule_kp, *c.schedule_ki)),
              f"{where} schedule_kp", "gains must not be negative (the sign is [controller] "
              "sign)")
        check(sc, c.kp is None and c.ki is None, f"{where} kp",
              "fixed gains (kp, ki) and a schedule (schedule_kp, schedule_ki): give one")
    check(sc, c.gyro_unit in RATE_UNITS, f"{where} gyro_unit",
          f"must be 'rad/s' or 'deg/s', got {c.gyro_unit!r}")
    check(sc, c.gyro_roll_axis in AXES, f"{where} gyro_roll_axis",
          f"must be one of {AXES}, got {c.gyro_roll_axis!r}")
    check(sc, c.stale_periods >= 1, f"{where} stale_periods", "must be at least 1")
    check(sc, c.max_valid_rate_rad_s > 0, f"{where} max_valid_rate_rad_s", "must be positive")
    check(sc, c.output_rate_limit_deg_s == 0 or c.output_rate_limit_deg_s >= 1,
          f"{where} output_rate_limit_deg_s",
          "must be 0 (none) or at least 1 deg/s (slower would freeze the fins where they are)")
    for g in ("kp", "ki", "kd", "tf"):
        v = getattr(c, g)
        check(sc, v is None or v >= 0, f"{where} {g}", "must not be negative")
    check(sc, c.sign in (-1, 1), f"{where} sign", "must be +1 or -1")
    check(sc, c.max_deflection_deg > 0, f"{where} max_deflection_deg", "must be positive")
