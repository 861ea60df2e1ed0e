"""The roll-rate controller: one PID that is P, PI, PD or PID by its gains.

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
from typing import NamedTuple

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
    if new.form != old.form or new.tf != old.tf:
        d_new = 0.0 if not new.kd else d_new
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
