"""The booster's physics, compiled with numba: its mass properties, forces and moment, and one
classical RK4 step with the gimbal held (``StatePlant`` moves its actuators between steps).

A booster flight is 520 s of simulated time at a 200 Hz physics step: 416,000 evaluations of
the dynamics. In plain CPython they were two thirds of a whole in-process flight's time;
compiled, the flight loop takes 0.4 of the time it took (docs/speed.md). The equations are
those of ``booster.py``'s docstring; ``booster.py``'s ``mass_properties``, ``forces``,
``ambient`` and ``dynamics`` call these functions, so the design, the tests and the plant read
one implementation. They are ordinary Python (``NUMBA_DISABLE_JIT=1`` runs them as such).

Layouts (float64 arrays):

- state ``y``: x, z, vx, vz, theta, q (``booster.py``)
- parameters ``k``: the two stages' blocks (``S1``, ``S2`` plus a ``ST_*`` field), then
  ``K_*``; ``pack`` builds it from ``BoosterSpec.params``' dict
- tables: the wind's heights and speeds, the drag table's Mach numbers and C_D, the ISA's
  layers (``_rocket_kernel.air``'s)

numba's cache follows this file only: after an edit of ``_rocket_kernel``'s ``air`` or
``interp``, which these functions call, delete ``__pycache__/_booster_kernel*.nb*`` so that
they are compiled again.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bridge.wire.atmosphere import _BASES, EARTH_RADIUS_M, GAMMA_AIR, R_AIR, TOP_GEOPOTENTIAL_M
from plant_server.vehicles import _rocket_kernel as _rk

# the rocket's air and interp, interpreted until ``compile`` puts numba's in their place
from plant_server.vehicles._rocket_kernel import _jit, air, interp  # noqa: E402

MU_EARTH = 3.986004418e14  # [m^3/s^2]; the document's appendix has 3.956004415e14
R_EARTH = 6_371_000.0

# a stage's block
(ST_LENGTH, ST_DRY, ST_PROP, ST_TANK_BOTTOM, ST_TANK_LEN, ST_ENGINES, ST_MDOT, ST_T_VAC, ST_AREA,
 ST_BURN, ST_LIMIT, ST_GIMBAL_Z) = range(12)
S1, S2 = 0, 12
(K_COAST, K_DIAMETER, K_REF_AREA, K_PAYLOAD, K_PAYLOAD_LEN, K_NOSE_TO_PAYLOAD, K_CP_FROM_NOSE,
 K_CNA, K_GUST, K_GUST_T0, K_GUST_DT) = range(24, 35)
N_PARAM = 35
_STAGE_KEYS = ("length", "dry", "prop", "tank_bottom", "tank_len", "engines", "mdot", "t_vac",
               "area", "burn_s", "limit", "gimbal_z")
_BODY_KEYS = ("coast_s", "diameter", "area", "payload", "payload_len", "nose_to_payload",
              "cp_from_nose", "cna", "gust", "gust_t0", "gust_dt")

# the parts of ``mass``' tuple
M_STAGE, M_MASS, M_CM, M_INERTIA, M_BURNING, M_L_T, M_L_CP, M_LIMIT = range(8)

LAYERS = np.array(_BASES)
# the geometric height of the ISA's top (84.852 km geopotential), less a metre
ISA_TOP_M = TOP_GEOPOTENTIAL_M * EARTH_RADIUS_M / (EARTH_RADIUS_M - TOP_GEOPOTENTIAL_M) - 1.0


class Packed(NamedTuple):
    """The parameters as the kernel reads them."""

    k: np.ndarray
    wind_z: np.ndarray
    wind_v: np.ndarray
    mach: np.ndarray
    cd: np.ndarray


def pack(p: dict) -> Packed:
    """``BoosterSpec.params``' dict as arrays."""
    k = np.zeros(N_PARAM)
    for base, stage in ((S1, p["s1"]), (S2, p["s2"])):
        k[base:base + len(_STAGE_KEYS)] = [stage[name] for name in _STAGE_KEYS]
    k[K_COAST:K_COAST + len(_BODY_KEYS)] = [p[name] for name in _BODY_KEYS]
    return Packed(k, np.array(p["wind_z"], dtype=float), np.array(p["wind_v"], dtype=float),
                  np.array(p["cd"].mach), np.array(p["cd"].cd))


def ambient(z, layers):
    """Pressure [Pa], density [kg/m^3], speed of sound [m/s] at height ``z``: the ISA, and
    above its top its last layer's temperature held, pressure falling exponentially."""
    if z <= ISA_TOP_M:
        return air(max(z, -4000.0), layers)
    p, rho, a = air(ISA_TOP_M, layers)
    t = a * a / (GAMMA_AIR * R_AIR)
    f = math.exp(-(z - ISA_TOP_M) / (R_AIR * t / 9.5))  # over the scale height there [m]
    return p * f, rho * f, a


def wind(t, z, k, wind_z, wind_v):
    """The horizontal wind at height ``z`` and time ``t``: the profile and the gust on it."""
    w = interp(wind_z, wind_v, z)
    t0, dur = k[K_GUST_T0], k[K_GUST_DT]
    if dur > 0.0 and t0 <= t < t0 + dur:
        w += 0.5 * k[K_GUST] * (1.0 - math.cos(2.0 * math.pi * (t - t0) / dur))
    return w


def _part_inertia(m, c, length, r2, cm):
    return m * (length * length / 12.0 + r2 / 4.0 + (c - cm) * (c - cm))


def mass(t, k):
    """(stage, mass, centre of mass above the bottom, pitch inertia, the burning stage's block
    (``S1``, ``S2``, or -1 while coasting), gimbal arm, centre of pressure arm, gimbal limit)
    at time ``t``: each stage's structure a uniform cylinder, its propellant a column filling
    its tank from the bottom, the payload a cylinder under the nose."""
    t1 = k[S1 + ST_BURN]
    if t < t1:
        stage, prop1, prop2, burning = 1, k[S1 + ST_PROP] - k[S1 + ST_MDOT] * t, k[S2 + ST_PROP], S1
    else:
        stage, prop1 = 2, 0.0
        burning_t = t - t1 - k[K_COAST]
        prop2 = k[S2 + ST_PROP] - k[S2 + ST_MDOT] * min(max(burning_t, 0.0), k[S2 + ST_BURN])
        burning = S2 if 0.0 <= burning_t < k[S2 + ST_BURN] else -1
    r2 = 0.25 * k[K_DIAMETER] * k[K_DIAMETER]
    # the parts, the lowest first: the first stage's structure and propellant while it
    # flies (nothing after), the second's, the payload
    base = k[S1 + ST_LENGTH] if stage == 1 else 0.0
    len2, pay_len, nose = k[S2 + ST_LENGTH], k[K_PAYLOAD_LEN], k[K_NOSE_TO_PAYLOAD]
    fill2 = k[S2 + ST_TANK_LEN] * prop2 / k[S2 + ST_PROP]
    top = base + len2 + nose + pay_len
    m_d, c_d, l_d = k[S2 + ST_DRY], base + len2 / 2.0, len2
    m_p, c_p, l_p = prop2, base + k[S2 + ST_TANK_BOTTOM] + fill2 / 2.0, fill2
    m_y, c_y, l_y = k[K_PAYLOAD], top - nose - pay_len / 2.0, pay_len
    m1d = m1p = c1d = c1p = l1d = l1p = 0.0
    if stage == 1:
        fill1 = k[S1 + ST_TANK_LEN] * prop1 / k[S1 + ST_PROP]
        m1d, c1d, l1d = k[S1 + ST_DRY], k[S1 + ST_LENGTH] / 2.0, k[S1 + ST_LENGTH]
        m1p, c1p, l1p = prop1, k[S1 + ST_TANK_BOTTOM] + fill1 / 2.0, fill1
    m = m1d + m1p + m_d + m_p + m_y
    cm = (m1d * c1d + m1p * c1p + m_d * c_d + m_p * c_p + m_y * c_y) / m
    inertia = (_part_inertia(m1d, c1d, l1d, r2, cm) + _part_inertia(m1p, c1p, l1p, r2, cm)
               + _part_inertia(m_d, c_d, l_d, r2, cm) + _part_inertia(m_p, c_p, l_p, r2, cm)
               + _part_inertia(m_y, c_y, l_y, r2, cm))
    flying = S1 if stage == 1 else S2  # the gimbal is the stage's, above the vehicle's bottom
    return (stage, m, cm, inertia, burning, cm - k[flying + ST_GIMBAL_Z],
            (top - k[K_CP_FROM_NOSE]) - cm, k[flying + ST_LIMIT])


def thrust_at(pa, burning, k):
    """The burning stage's thrust at ambient pressure ``pa`` (eq. 5.4); 0 while coasting."""
    if burning < 0:
        return 0.0
    return k[burning + ST_ENGINES] * (k[burning + ST_T_VAC] - pa * k[burning + ST_AREA])


def forces(t, x, delta, k, wind_z, wind_v, mach_tab, cd_tab, layers, mp):
    """(pa, rho, wind, vrx, vrz, speed, qbar, alpha, mach, thrust, drag, normal, moment) at
    ``(t, x)`` with the gimbal at ``delta``; ``mp`` is ``mass(t, k)``."""
    z, vx, vz, theta = x[1], x[2], x[3], x[4]
    pa, rho, a = ambient(z, layers)
    w = wind(t, z, k, wind_z, wind_v)
    vrx, vrz = vx - w, vz
    speed = math.hypot(vrx, vrz)
    qbar = 0.5 * rho * speed * speed
    gamma = math.atan2(vrz, vrx) if speed > 1e-3 else theta
    alpha = remainder_tau(theta - gamma)
    mach = speed / a
    thrust = thrust_at(pa, mp[M_BURNING], k)
    drag = qbar * k[K_REF_AREA] * interp(mach_tab, cd_tab, mach)
    normal = qbar * k[K_REF_AREA] * k[K_CNA] * math.sin(alpha)
    moment = mp[M_L_CP] * normal - mp[M_L_T] * thrust * math.sin(delta)
    return pa, rho, w, vrx, vrz, speed, qbar, alpha, mach, thrust, drag, normal, moment


def remainder_tau(x):
    """``math.remainder(x, 2 pi)``: the angle in [-pi, pi], ties to the even multiple (exact
    for |x| up to 5 pi; an angle of attack is far inside that)."""
    tau = 2.0 * math.pi
    n = math.floor(x / tau + 0.5)
    r = x - n * tau
    if r > math.pi:
        r -= tau
        n += 1.0
    elif r < -math.pi:
        r += tau
        n -= 1.0
    if abs(r) == math.pi and n % 2.0 != 0.0:  # halfway: the even multiple
        r = -r
    return r


def derivs(t, y, delta, k, wind_z, wind_v, mach_tab, cd_tab, layers, dy):
    """Fill ``dy`` with dy/dt at ``(t, y)``, the gimbal at ``delta``."""
    mp = mass(t, k)
    f = forces(t, y, delta, k, wind_z, wind_v, mach_tab, cd_tab, layers, mp)
    vrx, vrz, speed, thrust, drag, normal, moment = f[3], f[4], f[5], f[9], f[10], f[11], f[12]
    z, vx, vz, theta = y[1], y[2], y[3], y[4]
    m = mp[M_MASS]
    ang = theta + delta
    ax = thrust * math.cos(ang) - normal * math.sin(theta)
    az = thrust * math.sin(ang) + normal * math.cos(theta)
    if speed > 1e-3:
        ax -= drag * vrx / speed
        az -= drag * vrz / speed
    g = MU_EARTH / ((R_EARTH + z) * (R_EARTH + z))
    dvx, dvz = ax / m, az / m - g
    if z <= 0.0 and dvz < 0.0 and vz <= 0.0:  # on the pad, the clamps carry the weight
        for j in range(6):
            dy[j] = 0.0
        return
    dy[0] = vx
    dy[1] = vz
    dy[2] = dvx
    dy[3] = dvz
    dy[4] = y[5]
    dy[5] = moment / mp[M_INERTIA]


def rk4_step(y, t_ns, step_ns, delta, k, wind_z, wind_v, mach_tab, cd_tab, layers, scratch):
    """One classical RK4 step of ``step_ns`` from ``t_ns`` (``plant.rk4``), the gimbal held at
    ``delta``; updates ``y`` in place. ``scratch``: a (5, 6) work array, so that the step
    allocates nothing."""
    k1, k2, k3, k4, tmp = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]
    t = t_ns * 1e-9
    dt = step_ns * 1e-9
    half = 0.5 * dt
    derivs(t, y, delta, k, wind_z, wind_v, mach_tab, cd_tab, layers, k1)
    for j in range(6):
        tmp[j] = y[j] + half * k1[j]
    derivs(t + half, tmp, delta, k, wind_z, wind_v, mach_tab, cd_tab, layers, k2)
    for j in range(6):
        tmp[j] = y[j] + half * k2[j]
    derivs(t + half, tmp, delta, k, wind_z, wind_v, mach_tab, cd_tab, layers, k3)
    for j in range(6):
        tmp[j] = y[j] + dt * k3[j]
    derivs(t + dt, tmp, delta, k, wind_z, wind_v, mach_tab, cd_tab, layers, k4)
    s = dt / 6.0
    for j in range(6):
        y[j] += s * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


# Interpreted until compiling pays, as the rocket's kernel (``_rocket_kernel.plan``): numba's
# import and the load of its cache cost about as much as the interpreted physics of
# ``COMPILE_AT_STEPS`` steps. A whole flight (520 s, 104,000 steps) compiles at once; a short
# one, and the design of the flight software (which calls ``mass`` and ``thrust_at`` along its
# reference trajectory, no RK4), never do. Compiled here rather than by decorators: the
# functions stay plain functions of the module's source, for mutation testing.
COMPILE_AT_STEPS = 10_000
_planned = 0


def plan(steps: int) -> None:
    """A flight of ``steps`` physics steps is about to run in this process: compile once the
    steps told of so far reach ``COMPILE_AT_STEPS``."""
    global _planned
    _planned += max(0, int(steps))
    if _planned >= COMPILE_AT_STEPS:
        compile()


def compiled() -> bool:
    """Whether the kernel's functions are numba's now."""
    return type(rk4_step).__module__.startswith("numba")


def compile() -> None:  # noqa: A001  (the module's own verb, as ``_rocket_kernel.compile``)
    """Put the compiled functions in the place of the interpreted ones, the rocket kernel's
    ``air`` and ``interp`` they call first (once; callers read them through the module)."""
    global air, interp, ambient, wind, _part_inertia, mass, thrust_at, forces, remainder_tau
    global derivs, rk4_step
    if compiled():
        return
    _rk.compile()
    air, interp = _rk.air, _rk.interp
    (ambient, wind, _part_inertia, mass, thrust_at, forces, remainder_tau, derivs, rk4_step) = (
        _jit(fn) for fn in (ambient, wind, _part_inertia, mass, thrust_at, forces,
                            remainder_tau, derivs, rk4_step))
