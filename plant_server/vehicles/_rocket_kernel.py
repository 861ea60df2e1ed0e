"""The plant's fixed-step integration kernel, compiled with numba.

This is the one hot loop of the stack: 1,000 steps per simulated second, four derivative
evaluations each. Interpreted, a step costs about 258 us here (the flight at about 4 times real
time, before any flight software or recording); under numba, about 2.6 us. The functions are
ordinary Python (numba compiles them on first use and caches the result beside this file), so
they read, and can be debugged with ``NUMBA_DISABLE_JIT=1``, like the rest of the code.

Compiling has a price of its own: numba's import and the load of its cache cost about 1.5 s of
a process's start here, what the interpreted kernel takes for about 6,000 steps. So the
functions stay interpreted until ``plan`` has been told of ``COMPILE_AT_STEPS`` steps in this
process (one long flight, or the flights of a campaign worker together), and ``compile`` then
puts the compiled ones in their place. Both fly the same flight, bit for bit
(``tests/test_kernel_modes.py``).

Layouts (float64 arrays, indices below):

- state ``y``: x, h, V, gamma, phi, p, rail, fin (servo position), z0..z3 (states of a
  transfer-function roll channel)
- parameters ``k``: see ``K_*``
- ``out`` after a call: dv/dt, dgamma/dt, mass, thrust, drag, qbar, mach, apogee
- ``tfa``, ``tfb``, ``tfc``: state-space form of a transfer-function roll channel (zero-padded
  to order 4), unused with the physics roll model

Two roll channels: the thesis's physics (``K_ROLL_TF`` = 0) or an identified transfer function
from fin deflection to roll rate (``K_ROLL_TF`` = 1), ``z' = A z + B u``, ``p = C z + D u``,
``u = (fin + disturbance) / input_unit``. Two atmospheres: the ISA (layers table) or an
exponential one (``K_ATM_EXP`` = 1), as Kerbal Space Program's ``rho0 exp(-h / H)``.

A fixed flight condition (``K_FIXED`` = 1, scenario ``[fixed_condition]``) holds mass, speed and
dynamic pressure and freezes the flight path: only the roll channel and the servo move. That
is how the thesis identified its roll model at six points of the flight (its table 4.1).

The fin servo is advanced once per step before the RK4 stages and held through them: first-order
lag toward the target, rate limit, dead band, and a jam flag for fault injection.
"""

from __future__ import annotations

import math

from bridge.wire.atmosphere import EARTH_RADIUS_M, G0, GAMMA_AIR, P_SL, R_AIR

Y_X, Y_H, Y_V, Y_GAMMA, Y_PHI, Y_P, Y_RAIL, Y_FIN, Y_Z0 = range(9)
TF_MAX_ORDER = 4
N_STATE = Y_Z0 + TF_MAX_ORDER

(K_WET, K_DRY, K_BURN, K_EXIT_AREA, K_REF_AREA, K_RAIL, K_RADIUS, K_DAMPING, K_CONTROL,
 K_MISALIGN, K_ATM_EXP, K_RHO0, K_SCALE_H, K_P0, K_SOUND, K_ROLL_TF, K_TF_D, K_TF_INPUT,
 K_TF_DIST, K_SERVO_ALPHA, K_SERVO_RATE, K_SERVO_DEADBAND, K_SERVO_JAM, K_N_ACTIVE,
 K_FIXED, K_FIX_MASS, K_FIX_SPEED, K_FIX_QBAR) = range(28)
N_PARAM = 28

O_DV, O_DGAMMA, O_MASS, O_THRUST, O_DRAG, O_QBAR, O_MACH, O_APOGEE = range(8)
N_OUT = 8

G = G0


def _jit(fn):
    """Compile with numba, caching the machine code beside this file (or wherever numba's
    cache locators find room). Where no cache can be written, compile on every start instead
    of failing: a few seconds of start-up, the same code."""
    from numba import njit

    try:
        return njit(cache=True)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return njit(cache=False)(fn)


def interp(xs, ys, x):
    """Linear interpolation, held constant beyond the ends (xs increasing)."""
    n = xs.shape[0]
    if x <= xs[0]:
        return ys[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    lo, hi = 0, n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xs[mid] <= x:
            lo = mid
        else:
            hi = mid
    return ys[lo] + (ys[hi] - ys[lo]) * (x - xs[lo]) / (xs[hi] - xs[lo])


def air(h_m, layers):
    """ISA pressure [Pa], density [kg/m^3], speed of sound [m/s] at geometric altitude h_m.
    ``layers`` rows: base geopotential altitude, lapse rate, base temperature, base pressure."""
    hg = EARTH_RADIUS_M * h_m / (EARTH_RADIUS_M + h_m)
    i = 0
    if hg >= layers[1, 0]:  # above the troposphere: find the layer
        while i + 1 < layers.shape[0] and hg >= layers[i + 1, 0]:
            i += 1
    dh = hg - layers[i, 0]
    lapse, t0, p0 = layers[i, 1], layers[i, 2], layers[i, 3]
    if lapse == 0.0:
        t = t0
        p = p0 * math.exp(-G * dh / (R_AIR * t0))
    else:
        t = t0 + lapse * dh
        p = p0 * (t / t0) ** (-G / (R_AIR * lapse))
    return p, p / (R_AIR * t), math.sqrt(GAMMA_AIR * R_AIR * t)


def atmosphere(h_m, k, layers):
    """Pressure, density, speed of sound of the scenario's atmosphere model."""
    if k[K_ATM_EXP] != 0.0:
        f = math.exp(-max(h_m, 0.0) / k[K_SCALE_H])
        return k[K_P0] * f, k[K_RHO0] * f, k[K_SOUND]
    return air(h_m, layers)


def tf_output(y, u, tfc, d):
    p = d * u
    for j in range(TF_MAX_ORDER):
        p += tfc[j] * y[Y_Z0 + j]
    return p


def derivs(t, y, fin, k, curve_t, curve_f, mach_tab, cd_tab, layers, tfa, tfb, tfc, dy, out):
    """Fill dy with dy/dt at time t; fill out with the forces behind it."""
    fixed = k[K_FIXED] != 0.0
    frac = min(max(t / k[K_BURN], 0.0), 1.0)
    m = k[K_FIX_MASS] if fixed else k[K_WET] - (k[K_WET] - k[K_DRY]) * frac
    h, vel, gamma, p = y[Y_H], y[Y_V], y[Y_GAMMA], y[Y_P]
    pres, rho, a = atmosphere(h, k, layers)
    t_sl = 0.0
    if not fixed and curve_t[0] < t < curve_t[curve_t.shape[0] - 1]:
        t_sl = interp(curve_t, curve_f, t)
    thrust = t_sl + (P_SL - pres) * k[K_EXIT_AREA] if t_sl > 0.0 else 0.0
    if fixed:  # the condition decides qbar; the density is what makes it at this speed
        vel = k[K_FIX_SPEED]
        qbar = k[K_FIX_QBAR]
        rho = 2.0 * qbar / (vel * vel)
    else:
        qbar = 0.5 * rho * vel * vel
    mach = vel / a
    drag = qbar * k[K_REF_AREA] * interp(mach_tab, cd_tab, mach)
    sg, cg = math.sin(gamma), math.cos(gamma)
    dv = (thrust - drag) / m - G * sg
    if fixed:
        dv = dgamma = 0.0
    elif y[Y_RAIL] < k[K_RAIL]:
        dgamma = 0.0
        if vel <= 0.0 and dv < 0.0:
            dv = 0.0  # on the pad, the rail carries the weight
    elif vel > 1e-6:
        dgamma = -(G / vel) * cg
    else:
        dgamma = 0.0
    moving = 0.0 if fixed else 1.0
    dy[Y_X] = moving * vel * cg
    dy[Y_H] = moving * vel * sg
    dy[Y_V] = dv
    dy[Y_GAMMA] = dgamma
    dy[Y_RAIL] = vel if not fixed and y[Y_RAIL] < k[K_RAIL] else 0.0
    dy[Y_FIN] = 0.0  # the servo moves between steps, not within one
    if k[K_ROLL_TF] != 0.0:
        u = (fin + k[K_TF_DIST]) * k[K_TF_INPUT]
        for i in range(TF_MAX_ORDER):
            acc = tfb[i] * u
            for j in range(TF_MAX_ORDER):
                acc += tfa[i, j] * y[Y_Z0 + j]
            dy[Y_Z0 + i] = acc
        dy[Y_PHI] = tf_output(y, u, tfc, k[K_TF_D])
        dy[Y_P] = 0.0  # p is an output of the transfer function, set after each step
    else:
        inertia = 0.5 * m * k[K_RADIUS] * k[K_RADIUS]
        moment = -rho * vel * k[K_DAMPING] * p + qbar * (k[K_CONTROL] * fin + k[K_MISALIGN])
        dy[Y_PHI] = p
        dy[Y_P] = moment / inertia

    out[O_DV] = dv
    out[O_DGAMMA] = dgamma
    out[O_MASS] = m
    out[O_THRUST] = thrust
    out[O_DRAG] = drag
    out[O_QBAR] = qbar
    out[O_MACH] = mach


def servo_step(pos, target, dt, k):
    """The fin servo's position after one step toward ``target`` [rad]."""
    if k[K_SERVO_JAM] != 0.0:
        return pos
    err = target - pos
    if abs(err) <= k[K_SERVO_DEADBAND]:
        return pos
    move = err * k[K_SERVO_ALPHA]  # 1 - exp(-dt / tau): the first-order lag over one step
    rate = k[K_SERVO_RATE]
    if rate > 0.0:
        lim = rate * dt
        move = min(max(move, -lim), lim)
    return pos + move


def advance(y, t0_ns, step_ns, steps, fin, k, curve_t, curve_f, mach_tab, cd_tab, layers, tfa,
            tfb, tfc, out, scratch):
    """Integrate ``steps`` classical RK4 steps of ``step_ns`` from ``t0_ns``, the servo driving
    the fin toward the target ``fin``. Only the first ``k[K_N_ACTIVE]`` states are integrated
    (the transfer-function states exist only when the roll channel is one).
    Time is kept in integer nanoseconds, so the result does not depend on how a flight is cut
    into calls (ten calls of one step give the same bits as one call of ten).
    Updates y and out in place (out[O_APOGEE] keeps the highest altitude seen). ``scratch`` is
    a (5, N_STATE) work array, passed in so the hot loop allocates nothing."""
    n = int(k[K_N_ACTIVE])
    k1 = scratch[0]
    k2 = scratch[1]
    k3 = scratch[2]
    k4 = scratch[3]
    tmp = scratch[4]
    dt = step_ns * 1e-9
    half = 0.5 * dt
    for i in range(steps):
        t = (t0_ns + i * step_ns) * 1e-9
        y[Y_FIN] = servo_step(y[Y_FIN], fin, dt, k)
        pos = y[Y_FIN]
        # (tables passed one by one: a *tuple here costs numba a third of the step)
        derivs(t, y, pos, k, curve_t, curve_f, mach_tab, cd_tab, layers, tfa, tfb, tfc, k1,
               out)
        for j in range(n):
            tmp[j] = y[j] + half * k1[j]
        derivs(t + half, tmp, pos, k, curve_t, curve_f, mach_tab, cd_tab, layers, tfa, tfb,
               tfc, k2, out)
        for j in range(n):
            tmp[j] = y[j] + half * k2[j]
        derivs(t + half, tmp, pos, k, curve_t, curve_f, mach_tab, cd_tab, layers, tfa, tfb,
               tfc, k3, out)
        for j in range(n):
            tmp[j] = y[j] + dt * k3[j]
        derivs(t + dt, tmp, pos, k, curve_t, curve_f, mach_tab, cd_tab, layers, tfa, tfb,
               tfc, k4, out)
        for j in range(n):
            y[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        if k[K_ROLL_TF] != 0.0:
            y[Y_P] = tf_output(y, (pos + k[K_TF_DIST]) * k[K_TF_INPUT], tfc, k[K_TF_D])
        if y[Y_RAIL] < k[K_RAIL] and y[Y_V] < 0.0:
            y[Y_V] = 0.0
        if y[Y_H] > out[O_APOGEE]:
            out[O_APOGEE] = y[Y_H]
    # forces at the end point, for sensors and the log
    t_end = (t0_ns + steps * step_ns) * 1e-9
    derivs(t_end, y, y[Y_FIN], k, curve_t, curve_f, mach_tab, cd_tab, layers, tfa, tfb, tfc,
           k1, out)


COMPILE_AT_STEPS = 5_000  # physics steps; about what numba's start costs, interpreted
_planned = 0  # the steps this process has been told of


def plan(steps: int) -> None:
    """A flight of ``steps`` physics steps is about to run in this process: compile the kernel
    once the steps told of so far reach ``COMPILE_AT_STEPS``. Rent until buying pays, so a
    process never spends more than twice what the better choice would have cost it."""
    global _planned
    _planned += max(0, int(steps))
    if _planned >= COMPILE_AT_STEPS:
        compile()


def compiled() -> bool:
    """Whether the kernel's functions are numba's now."""
    return type(advance).__module__.startswith("numba")


def compile() -> None:  # noqa: A001  (the module's own verb; builtins' compile is not used here)
    """Put the compiled functions in the place of the interpreted ones (once; the module's
    callers read them through the module, ``kn.advance``). Compiled here rather than by
    decorators: the functions above stay plain functions of the module's source, which is what
    mutation testing mutates (it leaves decorated functions alone); numba resolves the calls
    between them at the first call, when all are compiled."""
    global interp, air, atmosphere, tf_output, derivs, servo_step, advance
    if compiled():
        return
    interp, air, atmosphere, tf_output, derivs, servo_step, advance = (
        _jit(fn) for fn in (interp, air, atmosphere, tf_output, derivs, servo_step, advance))
