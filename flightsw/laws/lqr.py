"""State feedback: LQR on the measured state, or LQG with a discrete Kalman filter.

Design, when the flight software is configured (``configure``), from the vehicle's own
nonlinear equations (``VehicleSpec.model``): python-control linearises them at the operating
point (``control.linearize``), then ``control.lqr`` (or ``control.dlqr`` on the model
discretised at the control rate, ``discrete = true``) gives K for the scenario's Q and R; with
``estimator = "kalman"``, ``control.dlqe`` solves the filter's Riccati equation for the
measurements the scenario names (``measure``) and the filter runs in its "current" form
(``M = P C' (C P C' + V)^-1``): the estimate of step k already uses sample k. An estimator
needs an observable (A, C), full-state feedback needs every state measured; a design that
cannot be flown is refused with the rank that says why.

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

from bridge.wire.contract import Message, doc
from bridge.wire.scenario import check
from bridge.wire.units import unit_of
from flightsw.core import Law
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


class LqrState(NamedTuple):
    x_est: tuple[float, ...] = ()  # the estimate the last step acted on
    started: bool = False  # False until the first sample: the estimator starts from it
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


def linear_model(model):
    """(A, B) of a vehicle ``Model`` at its operating point, by python-control."""
    import control
    import numpy as np

    def f(t, x, u, params):
        return np.array(model.f(t, tuple(x), tuple(u), params))

    sys = control.nlsys(f, None, states=len(model.states), inputs=len(model.inputs),
                        outputs=len(model.states), params=model.params)
    lin = control.linearize(sys, list(model.x0), list(model.u0), params=model.params)
    return np.asarray(lin.A, dtype=float), np.asarray(lin.B, dtype=float)


def gains(a, b, q, r, discrete: bool, dt: float):
    """K, the closed-loop poles and the discretised (Ad, Bd) of a design."""
    import control
    import numpy as np

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    qm, rm = np.diag(q), np.diag(r)
    sysd = control.c2d(control.ss(a, b, np.eye(len(a)), np.zeros((len(a), b.shape[1]))), dt,
                       "zoh")
    if discrete:
        k, _, poles = control.dlqr(sysd.A, sysd.B, qm, rm)
    else:
        k, _, poles = control.lqr(a, b, qm, rm)
    return np.asarray(k), np.asarray(poles), np.asarray(sysd.A), np.asarray(sysd.B)


def ranks(a, b, c) -> tuple[int, int]:
    """(controllability rank of (A, B), observability rank of (A, C))."""
    import control
    import numpy as np

    return (int(np.linalg.matrix_rank(control.ctrb(a, b))),
            int(np.linalg.matrix_rank(control.obsv(a, c))))


def kalman_gain(ad, c, process_noise, measurement_noise):
    """The current-form filter gain ``M = P C' (C P C' + V)^-1`` with P, the prior's
    covariance, from ``control.dlqe`` (process noise on each state, white, per period)."""
    import control
    import numpy as np

    w = np.diag([s * s for s in process_noise])
    v = np.diag([s * s for s in measurement_noise])
    _, p, _ = control.dlqe(ad, np.eye(len(ad)), c, w, v)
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
        check(sc, len(section.q) == n, f"{where} q",
              f"one weight per state ({', '.join(spec.states)}): {n}, got {len(section.q)}")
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
        dt = sc.timing.control_period_ns * 1e-9
        a, b = linear_model(model)
        cm = np.zeros((len(measure), len(states)))
        for row, i in enumerate(index):
            cm[row, i] = 1.0
        ctrb_rank, obsv_rank = ranks(a, b, cm)
        if ctrb_rank < len(states):
            raise ValueError(f"{spec.kind} is not controllable at its operating point: the "
                             f"controllability matrix has rank {ctrb_rank} of {len(states)}")
        k, _, ad, bd = gains(a, b, c.q, c.r, c.discrete, dt)
        m = None
        if c.estimator == "kalman":
            if obsv_rank < len(states):
                raise ValueError(
                    f"measuring {', '.join(measure)} does not observe {spec.kind}: the "
                    f"observability matrix of (A, C) has rank {obsv_rank} of {len(states)}")
            m = _tuple2(kalman_gain(ad, cm, c.process_noise, c.measurement_noise))
        ref = sc.reference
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
            attitude=(pitch, rate))

    def initial_state(self, cfg: LqrConfig) -> LqrState:
        n_u = len(cfg.limits)
        return LqrState(x_est=cfg.x_op, bias=(0.0,) * n_u, outputs=(0.0,) * n_u)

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
        err = tuple(a - b for a, b in zip(x_est, cfg.x_ref, strict=True))
        fb = _matvec(cfg.k, err)
        raw = tuple(u0 - f + b for u0, f, b in zip(cfg.u_op, fb, state.bias, strict=True))
        out = tuple(min(max(u, -lim), lim) for u, lim in zip(raw, cfg.limits, strict=True))
        fade = math.exp(-dt / cfg.blend_s)
        state = state._replace(x_est=x_est, started=True,
                               bias=tuple(b * fade for b in state.bias))
        return state, out, (y, x_est, raw, out != raw)

    def info(self, cfg: LqrConfig, state: LqrState, t_ns, sample_seq, y, detail, outputs,
             failsafe: str = "") -> StateFeedbackInfo:
        if detail is None:
            meas = tuple(y) if y is not None else (math.nan,) * len(cfg.measure)
            est, raw, saturated = state.x_est, tuple(outputs), False
        else:
            meas, est, raw, saturated = detail
        return StateFeedbackInfo(
            seq=state.steps, sample_seq=sample_seq, t_ns=t_ns, measurement=tuple(meas),
            estimate=tuple(est), reference=cfg.x_ref, output_raw=tuple(raw),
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

    # --- parameters ---------------------------------------------------------------------------

    def params(self, cfg: LqrConfig) -> tuple[Param, ...]:
        out = [Param(f"LQ_Q{i + 1}", 0.0, 1e9, lambda k, s, i=i: k.q[i])
               for i in range(len(cfg.q))]
        out += [Param(f"LQ_R{j + 1}", 1e-9, 1e9, lambda k, s, j=j: k.r[j])
                for j in range(len(cfg.r))]
        out += [Param(f"LQ_K{j + 1}_{i + 1}", -1e12, 1e12, lambda k, s, j=j, i=i: k.k[j][i],
                      read_only=True)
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
            k, _, _, _ = gains(cfg.a, cfg.b, q, r, cfg.discrete, cfg.nominal_dt_s)
            new = cfg._replace(q=tuple(q), r=tuple(r), k=_tuple2(k))
            err = tuple(a - b for a, b in zip(state.x_est, cfg.x_ref, strict=True))
            old_fb, new_fb = _matvec(cfg.k, err), _matvec(new.k, err)
            bias = tuple(b + nf - of for b, nf, of in zip(state.bias, new_fb, old_fb,
                                                          strict=True))
            return new, state._replace(bias=bias)
        if name == "LQ_STALE_PER":
            return cfg._replace(stale_periods=int(value)), state
        if name == "LQ_BLEND_S":
            return cfg._replace(blend_s=value), state
        raise KeyError(name)


LAW = LqrLaw()
