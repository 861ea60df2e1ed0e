"""State feedback: LQR on the measured state, or LQG with a discrete Kalman filter.

Design, when the flight software is configured (``configure``), from the vehicle's own
nonlinear equations (``VehicleSpec.model``): they are linearised at the operating point
(``linear_model``, python-control's ``linearize`` to the bit), then scipy's Riccati solvers
give K for the scenario's Q and R, continuous or (``discrete = true``) on the model
discretised at the control rate with a zero-order hold: ``control.lqr`` and
``control.dlqr``'s K, computed ten times faster, as a weight changed in flight needs
(``gains``); with ``estimator = "kalman"``, scipy solves the filter's Riccati equation
(``control.dlqe``'s P) for the measurements the scenario names (``measure``) and the filter
runs in its "current" form (``M = P C' (C P C' + V)^-1``): the estimate of step k already
uses sample k. An estimator needs an observable (A, C), full-state feedback needs every state
measured; a design that cannot be flown is refused with the rank that says why. The flight
software never imports python-control (its import alone is seconds of every start); the
tests hold each of these pieces to python-control's own.

The step (``step``) is C-style: the configuration is numbers (tuples), the state a record,
the arithmetic plain loops; no library is called in flight::

    x_prior = x_op + Ad (x_est - x_op) + Bd (u_sent - u_op)     (kalman: the model's prediction)
    x_est   = x_prior + M (y - C x_prior)                       (kalman) | the measured state
    u       = sat(u_op - K (x_est - x_ref) + b),  b <- b exp(-dt / blend_s)

``b`` takes up the jump of a gain change (a ground station setting a Q or R weight: K is
designed again, and ``b`` keeps the command where it was, then fades), so no change kicks
the vehicle. Parameters (prefix ``LQ_``): ``LQ_Q<i>`` and ``LQ_R<j>`` (the diagonal weights),
``LQ_K<j>_<i>`` (the gains in force, read-only), ``LQ_STALE_PER``, ``LQ_BLEND_S``.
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
from flightsw.params import Param

ESTIMATORS = ("none", "kalman")


@dataclass(frozen=True)
class LqrController:
    """``[controller]`` of the state-feedback law."""

    law: str
    q: list[float]  # diagonal of Q, one weight per state of the vehicle
    r: list[float]  # diagonal of R, one weight per input
    measure: list[str] = ()  # sample fields fed back (states by name); default every state
    estimator: str = "none"  # "none": the measured states are the state; "kalman": estimated
    process_noise: list[float] = ()  # kalman: std of each state's disturbance per period
    measurement_noise: list[float] = ()  # kalman: std of each measurement
    discrete: bool = False  # dlqr on the model discretised at the control rate (zoh)
    stale_periods: int = 3  # failsafe after this many periods without a sample
    max_valid: list[float] = ()  # failsafe on a measurement beyond this; 0 or absent: none
    output_rate_limit: float = 0.0  # command slew limit [unit/s]; 0: none
    blend_s: float = 0.5  # a gain change's bias fades with this time constant [s]
    attitude_pitch: str = ""  # the state a ground station is shown as pitch (ATTITUDE)
    attitude_pitchspeed: str = ""
    integral: list[str] = ()  # states whose error is integrated (LQI): q has a weight each
    schedule: str = ""  # a sample field the gains are scheduled over (the vehicle's design
    #                     points, VehicleSpec.design_points); "": one design
    stage: str = ""  # with a schedule: the sample field naming the set of points flying
    reference_over: str = ""  # a sample field the vehicle's reference programme runs over
    #                           (VehicleSpec.reference_points); "": the reference is fixed


class StateFeedbackInfo(Message, frozen=True):
    """What the state-feedback law computed in one step."""

    seq: Annotated[int, doc("control step counter")]
    sample_seq: Annotated[int, doc("seq of the sample this step answered")]
    t_ns: Annotated[int, doc("simulated time of that sample [ns]")]
    measurement: Annotated[tuple[float, ...], doc("the measurements fed back, in the "
                                                  "order of [controller] measure (SI)")]
    estimate: Annotated[tuple[float, ...], doc("the state the law acted on (SI, the "
                                               "vehicle's state order)")]
    reference: Annotated[tuple[float, ...], doc("the state it drives to")]
    output_raw: Annotated[tuple[float, ...], doc("commands before saturation")]
    outputs: Annotated[tuple[float, ...], doc("commands sent, in the actuators' units")]
    saturated: Annotated[bool, doc("true when a command was limited")]
    failsafe: Annotated[str, doc("why the outputs are held neutral; empty in control")]


class LqrConfig(NamedTuple):
    law: Any
    states: tuple[str, ...]
    integral_index: tuple[int, ...]  # states whose error is integrated, after the state in K
    measure: tuple[str, ...]
    measure_index: tuple[int, ...]  # the state each measurement reads
    a: tuple  # the linear model, continuous (kept to design again on a weight change)
    b: tuple
    q: tuple[float, ...]
    r: tuple[float, ...]
    k: tuple[tuple[float, ...], ...]  # gains, one row per input
    ad: tuple  # discretised at the control period (the estimator's model)
    bd: tuple
    m: tuple | None  # the Kalman filter's gain (current form); None: no estimator
    x_op: tuple[float, ...]
    u_op: tuple[float, ...]
    x_ref: tuple[float, ...]
    limits: tuple[float, ...]
    discrete: bool
    blend_s: float
    control_period_ns: int
    nominal_dt_s: float
    stale_periods: int
    max_valid: tuple[float, ...]
    output_rate: float
    units: tuple[str, ...]  # the measurements' units, for failsafe texts
    attitude: tuple[int, int]  # state indices of pitch and pitch rate, -1: none
    # gain schedule: (stage, value, A, B, K, limits) per design point, by stage and value;
    # () for one design (a, b, k, limits above)
    points: tuple = ()
    schedule_field: str = ""
    stage_field: str = ""
    # reference programme: (value, x_ref) points over the sample field reference_over
    ref_points: tuple = ()
    reference_over: str = ""


class LqrState(NamedTuple):
    x_est: tuple[float, ...] = ()  # the estimate the last step acted on
    started: bool = False  # False until the first sample: the estimator starts from it
    z: tuple[float, ...] = ()  # the integrated errors (integral states)
    stage: float = math.nan  # the design-point set of the last step (a schedule's stage)
    k_now: tuple = ()  # the gains the last step flew
    ref: tuple[float, ...] = ()  # the reference the last step drove to
    bias: tuple[float, ...] = ()  # the fading take-up of a gain change, per input
    last_t_ns: int = -1
    steps: int = 0
    invalid_samples: int = 0
    stale_periods: int = 0
    failsafe: str = ""
    outputs: tuple[float, ...] = ()


def _matvec(m, v):
    return tuple(sum(a * b for a, b in zip(row, v, strict=True)) for row in m)


def _tuple2(m) -> tuple:
    return tuple(tuple(float(x) for x in row) for row in m)


def linear_model(model, eps: float = 1e-6):
    """(A, B) of a vehicle ``Model`` at its operating point: the Jacobians of its right-hand
    side by forward differences of step ``eps``, the numerical linearisation of python-control
    (``control.linearize``, the same numbers bit for bit: ``tests/test_lqr_law.py`` holds them
    equal for every vehicle and design point). The flight software does not import
    python-control: its import (matplotlib, scipy.signal) costs about 4 s, more than all the
    rest of a flight software's start; the design tools use python-control itself."""
    import numpy as np

    def rhs(x, u):
        return np.asarray(model.f(0, tuple(x), tuple(u), model.params)).reshape(-1)

    x0, u0 = np.array(model.x0, dtype=float), np.array(model.u0, dtype=float)
    f0 = rhs(x0, u0)
    a, b = np.zeros((len(x0), len(x0))), np.zeros((len(x0), len(u0)))
    for i in range(len(x0)):
        dx = np.zeros(len(x0))
        dx[i] = eps
        a[:, i] = (rhs(x0 + dx, u0) - f0) / eps
    for i in range(len(u0)):
        du = np.zeros(len(u0))
        du[i] = eps
        b[:, i] = (rhs(x0, u0 + du) - f0) / eps
    return a, b


def augmented(a, b, integral_index=()):
    """(A, B) with an integral state for each state of ``integral_index``: ``z' = x_i``."""
    import numpy as np

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if not integral_index:
        return a, b
    n, ni = len(a), len(integral_index)
    aa = np.zeros((n + ni, n + ni))
    aa[:n, :n] = a
    for row, i in enumerate(integral_index):
        aa[n + row, i] = 1.0
    return aa, np.vstack([b, np.zeros((ni, b.shape[1]))])


def gains(a, b, q, r, discrete: bool, dt: float, integral_index=(), zoh: bool = True):
    """K (over the state and its integral states), the closed-loop poles and, with ``zoh``,
    the discretised (Ad, Bd) of the plant's state (without the integral states; else None).

    scipy's Riccati solvers, not python-control's ``lqr``/``dlqr`` (the same K to rounding,
    which ``tests/test_state_vehicles.py`` checks): a ground station's weight change designs
    K again between two control steps, at every design point of a schedule, and python-control
    spends ten times as long around the same solver."""
    import numpy as np
    import scipy.linalg as sl

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    qm, rm = np.diag(np.asarray(q, dtype=float)), np.diag(np.asarray(r, dtype=float))
    aa, ba = augmented(a, b, integral_index)
    if discrete:
        ad_aug, bd_aug = zoh_discretise(aa, ba, dt)
        p = sl.solve_discrete_are(ad_aug, bd_aug, qm, rm)
        k = np.linalg.solve(rm + bd_aug.T @ p @ bd_aug, bd_aug.T @ p @ ad_aug)
        poles = np.linalg.eigvals(ad_aug - bd_aug @ k)
    else:
        p = sl.solve_continuous_are(aa, ba, qm, rm)
        k = np.linalg.solve(rm, ba.T @ p)
        poles = np.linalg.eigvals(aa - ba @ k)
    if not zoh:
        return k, poles, None, None
    ad, bd = zoh_discretise(a, b, dt)
    return k, poles, ad, bd


def zoh_discretise(a, b, dt: float):
    """(Ad, Bd) of ``x' = A x + B u`` with the input held over ``dt`` (zero-order hold):
    the matrix exponential of ``[[A, B], [0, 0]] dt``."""
    import numpy as np
    import scipy.linalg as sl

    n, m = a.shape[0], b.shape[1]
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = a, b
    e = sl.expm(big * dt)
    return e[:n, :n], e[:n, n:]


def ranks(a, b, c) -> tuple[int, int]:
    """(controllability rank of (A, B), observability rank of (A, C)): the ranks of
    ``[B, AB, ..., A^(n-1) B]`` and of ``[C; CA; ...; C A^(n-1)]``, python-control's
    ``ctrb`` and ``obsv``."""
    import numpy as np

    a, b, c = (np.asarray(m, dtype=float) for m in (a, b, c))
    ctrb, obsv = [b], [c]
    for _ in range(1, len(a)):
        ctrb.append(a @ ctrb[-1])
        obsv.append(obsv[-1] @ a)
    return int(np.linalg.matrix_rank(np.hstack(ctrb))), int(np.linalg.matrix_rank(np.vstack(obsv)))


def kalman_gain(ad, c, process_noise, measurement_noise):
    """The current-form filter gain ``M = P C' (C P C' + V)^-1`` with P, the prior's
    covariance, the solution of the filter's Riccati equation (process noise on each state,
    white, per period): scipy's ``solve_discrete_are`` of the dual problem, as
    ``control.dlqe`` solves it (the same P, ``tests/test_lqr_law.py``)."""
    import numpy as np
    import scipy.linalg as sl

    ad, c = np.asarray(ad, dtype=float), np.asarray(c, dtype=float)
    w = np.diag([s * s for s in process_noise])
    v = np.diag([s * s for s in measurement_noise])
    p = sl.solve_discrete_are(ad.T, c.T, w, v)
    return p @ c.T @ np.linalg.inv(c @ p @ c.T + v)


class LqrLaw(Law):
    name = "lqr"
    description = "LQR state feedback, or LQG with a discrete Kalman filter"
    controller = LqrController
    info_type = StateFeedbackInfo
    vehicles = ()

    def validate(self, sc, section: LqrController, where: str) -> None:
        spec = sc.vehicle_spec
        n, m = len(spec.states), len(spec.actuators(sc))
        bad = [s for s in section.integral if s not in spec.states]
        check(sc, not bad, f"{where} integral",
              f"{bad[0] if bad else ''!r} is not a state of {spec.kind}")
        n_q = n + len(section.integral)
        check(sc, len(section.q) == n_q, f"{where} q",
              f"one weight per state ({', '.join(spec.states)})"
              + (f" and per integral ({', '.join(section.integral)})"
                 if section.integral else "") + f": {n_q}, got {len(section.q)}")
        check(sc, all(v >= 0 for v in section.q), f"{where} q",
              f"Q must be positive semi-definite: a diagonal weight is negative ({section.q})")
        check(sc, len(section.r) == m, f"{where} r", f"one weight per input: {m}, got "
              f"{len(section.r)}")
        check(sc, all(v > 0 for v in section.r), f"{where} r",
              f"R must be positive definite: every weight positive, got {section.r}")
        measure = section.measure or spec.states
        unknown = [s for s in measure if s not in spec.states]
        check(sc, not unknown, f"{where} measure",
              f"{unknown[0] if unknown else ''!r} is not a state of {spec.kind} "
              f"({', '.join(spec.states)})")
        check(sc, section.estimator in ESTIMATORS, f"{where} estimator",
              f"must be one of {ESTIMATORS}, got {section.estimator!r}")
        if section.estimator == "kalman":
            check(sc, len(section.process_noise) == n and all(
                v > 0 for v in section.process_noise), f"{where} process_noise",
                f"one positive std per state ({n})")
            check(sc, len(section.measurement_noise) == len(measure) and all(
                v > 0 for v in section.measurement_noise), f"{where} measurement_noise",
                f"one positive std per measurement ({len(measure)})")
        else:
            missing = [s for s in spec.states if s not in measure]
            check(sc, not missing, f"{where} measure",
                  f"without an estimator every state must be measured; {missing} is not "
                  "(estimator = \"kalman\" estimates it)")
        check(sc, section.stale_periods >= 1, f"{where} stale_periods", "must be at least 1")
        check(sc, not section.max_valid or len(section.max_valid) == len(measure),
              f"{where} max_valid", f"one limit per measurement ({len(measure)})")
        check(sc, section.output_rate_limit >= 0, f"{where} output_rate_limit",
              "must not be negative")
        check(sc, section.blend_s > 0, f"{where} blend_s", "must be positive")
        if section.schedule:
            names = [f.name for f in msgspec.structs.fields(spec.sample)]
            for f in ("schedule", "stage"):
                v = getattr(section, f)
                check(sc, not v or v in names, f"{where} {f}",
                      f"must be a field of the vehicle's sample, got {v!r}")
            check(sc, hasattr(spec, "design_points"), f"{where} schedule",
                  f"{spec.kind} has no design points to schedule over")
            check(sc, section.estimator == "none", f"{where} estimator",
                  "a gain schedule flies the measured state (no estimator)")
        check_reference_over(sc, section, where)
        for f in ("attitude_pitch", "attitude_pitchspeed"):
            v = getattr(section, f)
            check(sc, not v or v in spec.states, f"{where} {f}",
                  f"must name a state of {spec.kind}, got {v!r}")

    def configure(self, sc, section: LqrController | None = None, preset: str | None = None,
                  anti_windup: str = "conditional", **unknown) -> LqrConfig:
        if preset is not None:
            raise ValueError(f"the lqr law has no presets (got --controller {preset}); the "
                             f"scenario's controllers: {', '.join(sc.controllers) or 'none'}")
        if unknown:
            raise ValueError(f"the lqr law takes no {', '.join(sorted(unknown))}")
        import numpy as np

        c = section or sc.controller
        spec = sc.vehicle_spec
        model = spec.model(sc)
        states = tuple(model.states)
        measure = tuple(c.measure or states)
        index = tuple(states.index(s) for s in measure)
        integral = tuple(states.index(s) for s in c.integral)
        dt = sc.timing.control_period_ns * 1e-9
        a, b = linear_model(model)
        cm = np.zeros((len(measure), len(states)))
        for row, i in enumerate(index):
            cm[row, i] = 1.0
        ctrb_rank, obsv_rank = ranks(a, b, cm)
        if ctrb_rank < len(states):
            raise ValueError(f"{spec.kind} is not controllable at its operating point: the "
                             f"controllability matrix has rank {ctrb_rank} of {len(states)}")
        k, _, ad, bd = gains(a, b, c.q, c.r, c.discrete, dt, integral)
        points = ()
        if c.schedule:
            points = tuple(_design_point(stage, value, pm, lim, c, dt, integral)
                           for stage, value, pm, lim in spec.design_points(sc))
        m = None
        if c.estimator == "kalman":
            if obsv_rank < len(states):
                raise ValueError(
                    f"measuring {', '.join(measure)} does not observe {spec.kind}: the "
                    f"observability matrix of (A, C) has rank {obsv_rank} of {len(states)}")
            m = _tuple2(kalman_gain(ad, cm, c.process_noise, c.measurement_noise))
        ref = sc.reference
        ref_points = ()
        if c.reference_over:
            ref_points = tuple((float(v), tuple(float(a) for a in x))
                               for v, x in spec.reference_points(sc))
        limits = tuple(act.limit for act in spec.actuators(sc))
        pitch = states.index(c.attitude_pitch) if c.attitude_pitch else -1
        rate = states.index(c.attitude_pitchspeed) if c.attitude_pitchspeed else -1
        return LqrConfig(
            law=self, states=states, measure=measure, measure_index=index, a=_tuple2(a),
            b=_tuple2(b), q=tuple(c.q), r=tuple(c.r), k=_tuple2(k), ad=_tuple2(ad),
            bd=_tuple2(bd), m=m, x_op=tuple(model.x0), u_op=tuple(model.u0),
            x_ref=tuple(getattr(ref, s) for s in states), limits=limits, discrete=c.discrete,
            blend_s=c.blend_s, control_period_ns=sc.timing.control_period_ns,
            nominal_dt_s=dt, stale_periods=c.stale_periods,
            max_valid=tuple(c.max_valid) or (0.0,) * len(measure),
            output_rate=c.output_rate_limit, units=tuple(unit_of(s) for s in measure),
            attitude=(pitch, rate), integral_index=integral, points=points,
            schedule_field=c.schedule, stage_field=c.stage, ref_points=ref_points,
            reference_over=c.reference_over)

    def initial_state(self, cfg: LqrConfig) -> LqrState:
        n_u = len(cfg.limits)
        return LqrState(x_est=cfg.x_op, bias=(0.0,) * n_u, outputs=(0.0,) * n_u,
                        z=(0.0,) * len(cfg.integral_index), k_now=cfg.k)

    def measure(self, cfg: LqrConfig, sample) -> tuple[float, ...]:
        return tuple(getattr(sample, name) for name in cfg.measure)

    def sensor_names(self, cfg: LqrConfig):
        return tuple(zip(cfg.measure, cfg.units, strict=True))

    def output_noun(self, cfg) -> str:
        return "outputs"

    def step(self, cfg: LqrConfig, state: LqrState, sample, y, dt: float):
        if cfg.m is None or not state.started:
            # the measured states as measured; an estimator starts from them too, with the
            # others at the operating point, so its first innovation is not the whole state
            x = list(cfg.x_op if cfg.m is None else state.x_est)
            for i, v in zip(cfg.measure_index, y, strict=True):
                x[i] = v
            x_est = tuple(x)
        else:
            dx = tuple(a - b for a, b in zip(state.x_est, cfg.x_op, strict=True))
            du = tuple(a - b for a, b in zip(state.outputs, cfg.u_op, strict=True))
            prior = tuple(o + p + q for o, p, q in zip(
                cfg.x_op, _matvec(cfg.ad, dx), _matvec(cfg.bd, du), strict=True))
            innov = tuple(v - prior[i] for v, i in zip(y, cfg.measure_index, strict=True))
            x_est = tuple(p + c for p, c in zip(prior, _matvec(cfg.m, innov), strict=True))
        x_ref = reference_at(cfg.ref_points, getattr(sample, cfg.reference_over)) \
            if cfg.ref_points else cfg.x_ref
        err = tuple(a - b for a, b in zip(x_est, x_ref, strict=True))
        k, limits, stage = cfg.k, cfg.limits, math.nan
        bias = state.bias
        if cfg.points:
            stage = getattr(sample, cfg.stage_field) if cfg.stage_field else 0.0
            k, limits = scheduled(cfg.points, stage, getattr(sample, cfg.schedule_field))
            if state.started and stage != state.stage:  # a new set of points: bumpless
                before = _matvec(state.k_now, (*err, *state.z))
                after = _matvec(k, (*err, *state.z))
                bias = tuple(b + a - o for b, a, o in zip(bias, after, before, strict=True))
        z = state.z
        z_try = tuple(zi + err[i] * dt for zi, i in zip(z, cfg.integral_index, strict=True))

        def command(zz):
            fb = _matvec(k, (*err, *zz))
            return tuple(u0 - f + b for u0, f, b in zip(cfg.u_op, fb, bias, strict=True))

        raw = command(z_try)
        if z_try and any(abs(u) > lim for u, lim in zip(raw, limits, strict=True)):
            # saturated: the integrators may only move the command back into range
            held = command(z)
            if sum(abs(u) for u in raw) > sum(abs(u) for u in held):
                z_try, raw = z, held
        out = tuple(min(max(u, -lim), lim) for u, lim in zip(raw, limits, strict=True))
        fade = math.exp(-dt / cfg.blend_s)
        state = state._replace(x_est=x_est, started=True, z=z_try, stage=stage, k_now=k,
                               bias=tuple(b * fade for b in bias), ref=x_ref)
        return state, out, (y, x_est, raw, out != raw, x_ref)

    def info(self, cfg: LqrConfig, state: LqrState, t_ns, sample_seq, y, detail, outputs,
             failsafe: str = "") -> StateFeedbackInfo:
        if detail is None:
            meas = tuple(y) if y is not None else (math.nan,) * len(cfg.measure)
            est, raw, saturated = state.x_est, tuple(outputs), False
            x_ref = state.ref or cfg.x_ref
        else:
            meas, est, raw, saturated, x_ref = detail
        return StateFeedbackInfo(
            seq=state.steps, sample_seq=sample_seq, t_ns=t_ns, measurement=tuple(meas),
            estimate=tuple(est), reference=tuple(x_ref), output_raw=tuple(raw),
            outputs=tuple(outputs), saturated=saturated,
            failsafe=(failsafe or state.failsafe) if detail is None else "")

    def commands_of(self, info: StateFeedbackInfo) -> tuple[float, ...]:
        return info.outputs

    def attitude(self, cfg: LqrConfig, info: StateFeedbackInfo, prev, dt: float):
        pitch, rate = cfg.attitude
        if pitch < 0 and rate < 0:
            return None
        est = info.estimate
        p = est[pitch] if pitch >= 0 and math.isfinite(est[pitch]) else prev[1]
        q = est[rate] if rate >= 0 and math.isfinite(est[rate]) else prev[4]
        return (0.0, p, 0.0, 0.0, q, 0.0)

    @staticmethod
    def _value(cfg: LqrConfig, state: LqrState) -> float:
        """The schedule's variable at the last step (its sample time, for a clock)."""
        return state.last_t_ns * 1e-9 if state.last_t_ns >= 0 else cfg.points[0][1]

    # --- parameters ---------------------------------------------------------------------------

    def params(self, cfg: LqrConfig) -> tuple[Param, ...]:
        out = [Param(f"LQ_Q{i + 1}", 0.0, 1e9, lambda k, s, i=i: k.q[i])
               for i in range(len(cfg.q))]
        out += [Param(f"LQ_R{j + 1}", 1e-9, 1e9, lambda k, s, j=j: k.r[j])
                for j in range(len(cfg.r))]
        out += [Param(f"LQ_K{j + 1}_{i + 1}", -1e12, 1e12,
                      lambda k, s, j=j, i=i: (s.k_now or k.k)[j][i], read_only=True)
                for j in range(len(cfg.k)) for i in range(len(cfg.k[j]))]
        out += [Param("LQ_STALE_PER", 1.0, 1000.0, lambda k, s: float(k.stale_periods),
                      integer=True),
                Param("LQ_BLEND_S", 0.01, 100.0, lambda k, s: k.blend_s)]
        return tuple(out)

    def apply_param(self, cfg: LqrConfig, state: LqrState, name: str, value: float):
        """A weight designs K again (python-control, between two steps); the bias takes up
        the command's jump at the estimate in force, so the change is bumpless."""
        if name.startswith(("LQ_Q", "LQ_R")):
            which, i = name[3], int(name[4:]) - 1
            q, r = list(cfg.q), list(cfg.r)
            (q if which == "Q" else r)[i] = value
            dt, ii = cfg.nominal_dt_s, cfg.integral_index
            k, _, _, _ = gains(cfg.a, cfg.b, q, r, cfg.discrete, dt, ii)
            points = tuple((st, v, a, b, _tuple2(gains(a, b, q, r, cfg.discrete, dt, ii,
                                                       zoh=False)[0]), lim)
                           for st, v, a, b, _k, lim in cfg.points)
            new = cfg._replace(q=tuple(q), r=tuple(r), k=_tuple2(k), points=points)
            x_ref = state.ref or cfg.x_ref
            err = (*(a - b for a, b in zip(state.x_est, x_ref, strict=True)), *state.z)
            k_old = state.k_now or cfg.k
            k_new = new.k if not points else scheduled(points, state.stage, self._value(
                cfg, state))[0]
            old_fb, new_fb = _matvec(k_old, err), _matvec(k_new, err)
            bias = tuple(b + nf - of for b, nf, of in zip(state.bias, new_fb, old_fb,
                                                          strict=True))
            return new, state._replace(bias=bias, k_now=k_new)
        if name == "LQ_STALE_PER":
            return cfg._replace(stale_periods=int(value)), state
        if name == "LQ_BLEND_S":
            return cfg._replace(blend_s=value), state
        raise KeyError(name)


LAW = LqrLaw()


def _design_point(stage, value, model, limit, c: LqrController, dt: float, integral):
    a, b = linear_model(model)
    k = gains(a, b, c.q, c.r, c.discrete, dt, integral, zoh=False)[0]
    return (float(stage), float(value), _tuple2(a), _tuple2(b), _tuple2(k), (float(limit),))


def scheduled(points: tuple, stage: float, value: float):
    """(K, limits) at ``value`` among the design points of ``stage``: linear between the two
    around it, the end's beyond (a stage with no points takes the nearest stage's)."""
    own = [p for p in points if p[0] == stage] or \
        [p for p in points if p[0] == min((q[0] for q in points),
                                            key=lambda s: abs(s - stage))]
    if value <= own[0][1] or len(own) == 1:
        return own[0][4], own[0][5]
    for lo, hi in zip(own, own[1:], strict=False):
        if value <= hi[1]:
            f = (value - lo[1]) / (hi[1] - lo[1])
            k = tuple(tuple(a + f * (b - a) for a, b in zip(ra, rb, strict=True))
                      for ra, rb in zip(lo[4], hi[4], strict=True))
            return k, lo[5]
    return own[-1][4], own[-1][5]
