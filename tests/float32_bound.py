"""How far the C law (float32, ``flightsw/c``) may be from the Python law (float64,
``flightsw.laws.pid`` and ``flightsw.core``) on the same inputs: a running error bound.

Float32 arithmetic (IEEE 754, round to nearest, no fused multiply-add: the Makefile builds
with ``-ffp-contract=off``) rounds each operation as ``fl(x op y) = (x op y)(1 + r) + a``
with ``|r| <= U = 2**-24`` and ``|a| <= ETA = 2**-150`` (underflow; products and quotients
only, sums are exact when they underflow). The C law does the Python law's operations in the
Python law's order, so each quantity can be carried as its float64 value ``v`` (the Python
law's own, bit for bit) and a bound ``e`` on how far the C law's float32 value is from it:

    x + y, x - y:  e_x + e_y + U |v|
    x * y:         |y| e_x + |x| e_y + U |v| + ETA
    x / y:         (e_x + |v| e_y) / |y| + U |v| + ETA
    saturation, clamps (1-Lipschitz):  the largest error of what goes in

Inputs the test gives both laws as the same float32 values carry no error; the C loop's dt
(``(float)diff / 1e9f``, two roundings) carries ``(2 U + 2**-45) dt`` against Python's
``diff * 1e-9``. Along a sequence the errors of the state (integrator, filtered derivative,
last error, last fin command) are carried into the next step. The bound is first order: the
products of two errors it drops, and the float64 reference's own rounding (2**-53 an
operation), are below 2**-20 of it wherever the operands' relative errors are small, which
they are (dt's is 2 U, the gains are exact); the tolerance is the bound times ``SLACK``.

Decisions. Saturation and clamps are continuous: their outputs agree within the bound
whichever side each law takes. The conditional anti-windup's decision is not: holding the
integrator or not moves it by a whole ``Ki e dt``. It is certain when ``u_try`` is farther
from the limit than its bound and ``i_new`` farther from the old integrator than theirs; then
the C law must take the Python law's branch. Inside that band either branch is right, and the
test accepts the C law's if it matches that branch (computed by the Python law) within that
branch's bound. ``saturated`` flags must agree outside the band ``| |u_raw| - limit | <= e``.
Validity (non-finite inputs, dt <= 0) must agree exactly.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from bridge.wire.contract import float32
from flightsw.core import DT_BAND
from flightsw.laws.pid import PidGains, PidInfo, PidLimits, PidState, saturate
from flightsw.laws.roll import LoopConfig, LoopState

U = 2.0 ** -24  # unit roundoff of float32
ETA = 2.0 ** -150  # half the smallest float32 subnormal
DT_REL = 2 * U + 2.0 ** -45  # the C loop's dt against Python's, relative
SLACK = 1.0 + 2.0 ** -10  # for the dropped second-order terms


class B(NamedTuple):
    """A value of the Python law and the bound on the C law's distance from it."""
    v: float
    e: float = 0.0


def _add(a: B, b: B) -> B:
    v = a.v + b.v
    return B(v, a.e + b.e + U * abs(v))


def _sub(a: B, b: B) -> B:
    v = a.v - b.v
    return B(v, a.e + b.e + U * abs(v))


def _mul(a: B, b: B) -> B:
    v = a.v * b.v
    return B(v, abs(b.v) * a.e + abs(a.v) * b.e + U * abs(v) + ETA)


def _div(a: B, b: B) -> B:
    v = a.v / b.v
    return B(v, (a.e + abs(v) * b.e) / abs(b.v) + U * abs(v) + ETA)


def _above(a: B, x: float) -> bool | None:
    """Whether the C law finds ``a > x``: True, False, or None inside the rounding band."""
    if a.v - a.e > x:
        return True
    if a.v + a.e <= x:
        return False
    return None


def _and(a: bool | None, b: bool | None) -> bool | None:
    if a is False or b is False:
        return False
    return None if a is None or b is None else True


def _or(a: bool | None, b: bool | None) -> bool | None:
    if a is True or b is True:
        return True
    return None if a is None or b is None else False


class StateError(NamedTuple):
    """Bounds on the C state's distance from the Python state's."""
    integrator: float = 0.0
    derivative: float = 0.0
    prev_error: float = 0.0
    fin: float = 0.0


NO_ERROR = StateError()


class PidBound(NamedTuple):
    valid: bool
    error: B
    p: B
    i: B  # the new integrator
    d: B
    output_raw: B
    output: B
    ambiguous: bool  # the conditional anti-windup decision is inside the rounding band
    held: bool  # the branch this bound is of: the integrator held (True) or updated
    saturated_certain: bool  # outside the band, the saturated flags must agree

    def state_error(self, fin: float = 0.0) -> StateError:
        return StateError(self.i.e, self.d.e, self.error.e, fin)


def pid_bound(gains: PidGains, limits: PidLimits, state: PidState, reference: float,
              measurement: float, dt: float, err: StateError = NO_ERROR,
              err_dt: float = 0.0, branch: str | None = None, err_m: float = 0.0) -> PidBound:
    """The bound of one ``pid_step``. ``branch`` ("held" or "free") picks the conditional
    anti-windup's branch when the decision is ambiguous; otherwise the Python law's is used.
    ``err_m``: how far the C law's measurement may be from the Python law's."""
    e = _sub(B(reference), B(measurement, err_m))
    none = B(0.0)
    if not (math.isfinite(e.v) and math.isfinite(dt) and dt > 0.0):
        return PidBound(False, e, none, none, none, none, none, False, False, True)
    p = _mul(B(gains.kp), e)
    if not state.started:
        d = B(0.0)
    else:
        num = _add(_mul(B(gains.tf), B(state.derivative, err.derivative)),
                   _mul(B(gains.kd), _sub(e, B(state.prev_error, err.prev_error))))
        d = _div(num, _add(B(gains.tf), B(dt, err_dt)))
    lim = limits.output_limit
    i_old = B(state.integrator, err.integrator)
    i_new = _add(i_old, _mul(_mul(B(gains.ki), e), B(dt, err_dt)))
    if limits.anti_windup != "none":
        i_new = B(saturate(i_new.v, lim), i_new.e)
    ambiguous, held = False, False
    if limits.anti_windup == "conditional":
        u_try = _add(_add(p, i_new), d)
        band = i_new.e + i_old.e
        growing = _or(_and(_above(u_try, lim), _above(B(i_new.v - i_old.v, band), 0.0)),
                      _and(_above(B(-u_try.v, u_try.e), lim),
                           _above(B(i_old.v - i_new.v, band), 0.0)))
        ambiguous = growing is None
        if ambiguous and branch is not None:
            held = branch == "held"
        else:  # the Python law's decision (the C law's too, when it is certain)
            held = (u_try.v > lim and i_new.v > i_old.v) or (u_try.v < -lim and
                                                              i_new.v < i_old.v)
        if held:
            i_new = i_old
    u_raw = _add(_add(p, i_new), d)
    u = B(saturate(u_raw.v, lim), u_raw.e)
    saturated_certain = abs(abs(u_raw.v) - lim) > u_raw.e
    return PidBound(True, e, p, i_new, d, u_raw, u, ambiguous, held, saturated_certain)


class LoopBound(NamedTuple):
    pid: PidBound | None  # None when the law did not run this period
    fin: float  # bound on the fin command's distance (from the Python one rounded to float32)
    dt_s: float  # the Python loop's dt; 0 when the law did not run
    err: StateError  # to carry into the next period


def loop_bound(cfg: LoopConfig, state: LoopState, measurement: float | None, t_ns: int,
               err: StateError, branch: str | None = None, err_m: float = 0.0) -> LoopBound:
    """The bound of one ``control_step`` (``measurement``: the sample's roll rate [rad/s],
    None without a sample), following its decisions: failsafe, hold, resume, dt clamp."""
    if measurement is None:
        if state.stale_periods + 1 < cfg.stale_periods:
            return LoopBound(None, err.fin, 0.0, err)  # the last command held
        return LoopBound(None, 0.0, 0.0, err._replace(fin=0.0))  # stale: neutral
    if not math.isfinite(measurement) or abs(measurement) > cfg.max_valid_rate_rad_s:
        return LoopBound(None, 0.0, 0.0, err._replace(fin=0.0))
    pid_state, last_t = state.pid, state.last_t_ns
    if state.failsafe:
        pid_state, last_t = pid_state._replace(started=False), -1
    nominal = cfg.nominal_dt_s
    dt = nominal if last_t < 0 else min(max((t_ns - last_t) * 1e-9, DT_BAND[0] * nominal),
                                        DT_BAND[1] * nominal)
    err_dt = DT_REL * dt
    b = pid_bound(cfg.gains, cfg.limits, pid_state, cfg.reference_rad_s, measurement, dt,
                  err, err_dt, branch, err_m)
    fin = _mul(B(cfg.sign * b.output.v, b.output.e), B(cfg.output_scale_rad))
    if cfg.output_rate_rad_s:
        step = _mul(B(cfg.output_rate_rad_s), B(dt, err_dt))
        lo = _sub(B(state.fin_rad, err.fin), step)
        hi = _add(B(state.fin_rad, err.fin), step)
        fin = B(min(max(fin.v, lo.v), hi.v), max(fin.e, lo.e, hi.e))
    e_fin = fin.e + U * abs(fin.v)  # and the Python loop's own rounding to float32
    return LoopBound(b, e_fin, dt, b.state_error(e_fin))


def branch_law(gains: PidGains, limits: PidLimits, branch: str) -> tuple[PidGains, PidLimits]:
    """Gains and limits with which ``pid_step`` computes one branch of the conditional
    anti-windup whatever it would decide: "held" (the integrator kept: no integration, no
    clamp) or "free" (integrated and clamped)."""
    if branch == "held":
        return gains._replace(ki=0.0), limits._replace(anti_windup="none")
    return gains, limits._replace(anti_windup="clamp")


def float32_config(cfg: LoopConfig) -> LoopConfig:
    """The loop's configuration with every parameter the C loop holds in float rounded to
    float32, so that both laws start from the same numbers."""
    g = cfg.gains
    return cfg._replace(
        gains=g._replace(kp=float32(g.kp), ki=float32(g.ki), kd=float32(g.kd),
                         tf=float32(g.tf)),
        limits=cfg.limits._replace(output_limit=float32(cfg.limits.output_limit)),
        reference_rad_s=float32(cfg.reference_rad_s),
        output_scale_rad=float32(cfg.output_scale_rad),
        output_rate=float32(cfg.output_rate),
        max_valid=(float32(cfg.max_valid[0]),))


# --- the rule the tests assert ------------------------------------------------------------------

def _within(name: str, c: float, py: float, bound: float) -> list[str]:
    tol = bound * SLACK
    if abs(c - py) <= tol:
        return []
    return [f"{name}: C {c!r}, Python {py!r}: |difference| {abs(c - py):.3g} > bound {tol:.3g}"]


def pid_differences(c: tuple[PidState, PidInfo], py: tuple[PidState, PidInfo], b: PidBound,
                    state: PidState) -> list[str]:
    """What of the C law's step is not within the bound of the Python law's (``state``: the
    state both started from)."""
    (cs, ci), (ps, pi) = c, py
    if ci.valid != pi.valid:
        return [f"valid: C {ci.valid}, Python {pi.valid}"]
    if not ci.valid:
        out = [] if cs == state else [f"an invalid step changed the C state to {cs}"]
        return out + ([] if ci.output == 0.0 else [f"an invalid step gave {ci.output}"])
    out = []
    for name, cv, pv, bound in (
            ("output", ci.output, pi.output, b.output), ("output_raw", ci.output_raw,
                                                         pi.output_raw, b.output_raw),
            ("p", ci.p, pi.p, b.p), ("i", ci.i, pi.i, b.i), ("d", ci.d, pi.d, b.d),
            ("error", ci.error, pi.error, b.error),
            ("integrator", cs.integrator, ps.integrator, b.i),
            ("derivative", cs.derivative, ps.derivative, b.d),
            ("prev_error", cs.prev_error, ps.prev_error, b.error),
            ("state output", cs.output, ps.output, b.output)):
        out += _within(name, cv, pv, bound.e)
    if b.saturated_certain and ci.saturated != pi.saturated:
        out.append(f"saturated: C {ci.saturated}, Python {pi.saturated}")
    if not cs.started:
        out.append("the C state is not started after a valid step")
    return out


def _model_follows_the_law(b: PidBound, info: PidInfo) -> None:
    """The bound's values are the Python law's, bit for bit: it models the same operations."""
    if b.valid:
        assert (b.p.v, b.i.v, b.d.v, b.output_raw.v, b.output.v) == \
            (info.p, info.i, info.d, info.output_raw, info.output), "the bound's model drifted"


def check_pid_step(law, gains: PidGains, limits: PidLimits, state: PidState, reference: float,
                   measurement: float, dt: float) -> str:
    """One step of the C ``law`` (``flightsw.c_law.CLaw`` or alike) against ``pid_step``;
    an ``AssertionError`` listing what is out of bound. Returns which branch the C law took:
    "same" as the Python law, or "other" (only ever inside the rounding band)."""
    from flightsw.laws.pid import pid_step

    py = pid_step(gains, limits, state, reference, measurement, dt)
    b = pid_bound(gains, limits, state, reference, measurement, dt)
    _model_follows_the_law(b, py[1])
    c = law.pid_step(gains, limits, state, reference, measurement, dt)
    problems = pid_differences(c, py, b, state)
    if not problems:
        return "same"
    if b.ambiguous:
        alt = "free" if b.held else "held"
        py_alt = pid_step(*branch_law(gains, limits, alt), state, reference, measurement, dt)
        b_alt = pid_bound(gains, limits, state, reference, measurement, dt, branch=alt)
        _model_follows_the_law(b_alt, py_alt[1])
        others = pid_differences(c, py_alt, b_alt, state)
        if not others:
            return "other"
        problems += [f"and against the {alt} branch: {p}" for p in others]
    raise AssertionError("\n".join(problems) + f"\ninputs: {gains}, {limits}, {state}, "
                         f"reference {reference!r}, measurement {measurement!r}, dt {dt!r}")


def failsafe_kind(text: str) -> str:
    """``flightsw.core``'s failsafe text as the C loop's kind (``flightsw.c_law.FAILSAFES``)."""
    if not text:
        return ""
    if text.startswith("no gyro"):
        return "stale"
    return "not_finite" if text == "gyro not finite" else "over_range"


class LoopMirror:
    """``flightsw.core.control_step`` run alongside a C loop, with the bound of their
    distance carried from period to period. ``step`` takes what the C loop did in a period
    and asserts it is what the Python loop does within the bound, following the C loop's
    anti-windup branch where the decision is inside the rounding band. ``err_m_rel``: how far
    the C loop's measurement may be from the Python loop's, relative (a unit conversion)."""

    def __init__(self, cfg: LoopConfig, err_m_rel: float = 0.0):
        self.cfg = cfg
        self.state = LoopState(outputs=(0.0,) * cfg.n_fins)
        self.err = StateError()
        self.err_m_rel = err_m_rel
        self.steps = self.other_branch = 0
        self.worst = 0.0  # the largest |C - Python| / bound of a fin command seen
        self.worst_rad = 0.0  # the largest |C - Python| of a fin command seen

    def step(self, sample, t_ns: int, c_fin: float, c_pid: PidState | None,
             c_failsafe: str | None, c_status: str) -> None:
        """``c_pid``, ``c_failsafe``: the C loop's state after the period, None where the C
        loop is seen only from outside (its commands and status texts)."""
        from flightsw.core import control_step
        from flightsw.laws.roll import roll_rate_of

        cfg, state, err = self.cfg, self.state, self.err
        m = roll_rate_of(cfg, sample) if sample is not None else None
        err_m = self.err_m_rel * abs(m) if m is not None and math.isfinite(m) else 0.0
        b = loop_bound(cfg, state, m, t_ns, err, err_m=err_m)
        candidates = [(b, control_step(cfg, state, sample, t_ns))]
        if b.pid is not None and b.pid.ambiguous:
            alt = "free" if b.pid.held else "held"
            g, lim = branch_law(cfg.gains, cfg.limits, alt)
            candidates.append((loop_bound(cfg, state, m, t_ns, err, alt, err_m),
                               control_step(cfg._replace(gains=g, limits=lim), state, sample,
                                            t_ns)))
        problems: list[str] = []
        for k, (bk, (new_state, (fin, *_), _info, status)) in enumerate(candidates):
            p, e = new_state.pid, bk.err
            found = _within("fin", c_fin, fin, bk.fin)
            if c_pid is not None:
                found += _within("integrator", c_pid.integrator, p.integrator, e.integrator)
                if bk.pid is not None:
                    found += _within("derivative", c_pid.derivative, p.derivative,
                                     e.derivative)
                    found += _within("prev_error", c_pid.prev_error, p.prev_error,
                                     e.prev_error)
                if c_pid.started != p.started:
                    found.append(f"started: C {c_pid.started}, Python {p.started}")
            if c_failsafe is not None and c_failsafe != failsafe_kind(new_state.failsafe):
                found.append(f"failsafe: C {c_failsafe!r}, Python {new_state.failsafe!r}")
            if c_status != status:
                found.append(f"status: C {c_status!r}, Python {status!r}")
            if not found:
                self.state, self.err = new_state, e
                self.steps += 1
                self.other_branch += k
                self.worst_rad = max(self.worst_rad, abs(c_fin - fin))
                if bk.fin:
                    self.worst = max(self.worst, abs(c_fin - fin) / bk.fin)
                return
            problems += [f"{'the other branch: ' if k else ''}{x}" for x in found]
        raise AssertionError(f"period {self.steps} at t = {t_ns} ns, sample {sample}:\n"
                             + "\n".join(problems))
