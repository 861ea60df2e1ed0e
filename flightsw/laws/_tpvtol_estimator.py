"""What the tPVTOL's three controller families share below their control laws: their own
copy of the vehicle's model, and the estimator that turns the sensors into the document's
state x1..x8 (SPEC section 8; docs/vehicles.md).

The model is the scenario's ``[model]`` table, never the plant's ``[tpvtol]``: a plant with
another camera mass flies against the controllers' belief. Its coefficients are those of the
document's eqs. 14 and 30 (``a1 .. a6``, ``b1``); ``printed = True`` takes ``a2`` with the
document's ``- mu l2^2``, the default the ``+ mu l2^2`` of the derivation.

The estimator, C-style, plain arithmetic on floats:

- the body's pitch: the gyro integrated (the flight starts level and at rest, as the
  document's runs do; the IMU gives no attitude reference of its own);
- the camera joint: a constant-rate Kalman filter on the encoder (its steady-state gain from the
  filter's Riccati equation, computed once), its rate added to the gyro's for theta_C';
- the body's position, per axis: a Kalman filter driven by the accelerometer turned into the
  world frame (``R(theta_B) a + g``), corrected by each new fix (``fix_age_s`` tells a new
  fix from a held one: its time, ``t - age``, is later than the last one used);
- the camera frame's state from the body's by eq. 2 and its derivative.
"""

from __future__ import annotations

import math
from typing import NamedTuple

NOMINAL_VELOCITY_STD_M_S = 0.1  # the body's speed at the first fix, one sigma


class TpvtolModel(NamedTuple):
    """The controllers' model: Table 1's figures and eq. 14/30's coefficients."""

    m_b: float
    m_c: float
    m: float
    l12: float
    l2: float
    arm: float  # the rotor arm, l
    g: float
    a1: float
    a2: float
    a3: float
    a4: float  # m_C l2 / m: times the thrust, the thrust's torque on the camera joint
    a5: float  # m_B l12
    a6: float  # m_B l2


def model_of(body, printed: bool = False) -> TpvtolModel:
    """The model of a ``[model]`` table (``TpvtolBody``)."""
    m_b, m_c, l12, l2 = body.body_mass_kg, body.camera_mass_kg, body.l1_m + body.l11_m, \
        body.l2_m
    m = m_b + m_c
    mu = m_b * m_c / m
    a2 = body.camera_inertia_kg_m2 + (-mu if printed else mu) * l2 * l2
    return TpvtolModel(m_b=m_b, m_c=m_c, m=m, l12=l12, l2=l2, arm=body.rotor_arm_m,
                       g=body.gravity_m_s2, a1=body.body_inertia_kg_m2 + mu * l12 * l12,
                       a2=a2, a3=mu * l12 * l2, a4=m_c * l2 / m, a5=m_b * l12, a6=m_b * l2)


class EstimatorConfig(NamedTuple):
    joint_gain: tuple[float, float]  # the encoder filter's steady-state gain (angle, rate)
    accel_var: float  # the accelerometer's variance as the position filters take it
    fix_var: float  # the fix's variance
    l12: float
    l2: float
    g: float


def joint_gain(dt: float, encoder_noise: float, joint_accel: float) -> tuple[float, float]:
    """The current-form steady-state gain ``M = P C' (C P C' + R)^-1`` of a constant-rate
    Kalman filter on one encoder: white angular acceleration of ``joint_accel`` [rad/s^2]
    one sigma, the encoder's noise (quantisation included) ``encoder_noise`` [rad]. P, the
    prior's covariance, solves the filter's Riccati equation (scipy's
    ``solve_discrete_are``, the dual of the regulator's)."""
    import numpy as np
    from scipy.linalg import solve_discrete_are

    a = np.array([[1.0, dt], [0.0, 1.0]])
    g = np.array([[0.5 * dt * dt], [dt]])
    c = np.array([[1.0, 0.0]])
    r = encoder_noise ** 2
    p = solve_discrete_are(a.T, c.T, g @ g.T * joint_accel ** 2, np.array([[r]]))
    m = p @ c.T / (c @ p @ c.T + r)
    return float(m[0, 0]), float(m[1, 0])


def estimator_config(model: TpvtolModel, dt: float, encoder_noise: float, joint_accel: float,
                     accel_noise: float, fix_noise: float) -> EstimatorConfig:
    return EstimatorConfig(joint_gain=joint_gain(dt, encoder_noise, joint_accel),
                           accel_var=accel_noise * accel_noise, fix_var=fix_noise * fix_noise,
                           l12=model.l12, l2=model.l2, g=model.g)


class Axis(NamedTuple):
    """One position filter: the body's position and speed along a world axis, and their
    covariance."""

    p: float = 0.0
    v: float = 0.0
    pp: float = 0.0
    pv: float = 0.0
    vv: float = 0.0


class EstimatorState(NamedTuple):
    started: bool = False
    theta_b: float = 0.0
    theta_cb: float = 0.0
    omega_cb: float = 0.0
    x: Axis = Axis()
    z: Axis = Axis()
    last_fix_t_ns: int = -1


def predict(a: Axis, acc: float, dt: float, q: float) -> Axis:
    """``p += v dt + acc dt^2 / 2``, ``v += acc dt``; the covariance grows by the
    accelerometer's noise."""
    h = 0.5 * dt * dt
    pp = a.pp + 2.0 * dt * a.pv + dt * dt * a.vv + q * h * h
    pv = a.pv + dt * a.vv + q * h * dt
    vv = a.vv + q * dt * dt
    return Axis(a.p + a.v * dt + acc * h, a.v + acc * dt, pp, pv, vv)


def correct(a: Axis, fix: float, r: float) -> Axis:
    s = a.pp + r
    k0, k1 = a.pp / s, a.pv / s
    e = fix - a.p
    return Axis(a.p + k0 * e, a.v + k1 * e, (1.0 - k0) * a.pp, (1.0 - k0) * a.pv,
                a.vv - k1 * a.pv)


def estimate(cfg: EstimatorConfig, st: EstimatorState, y: tuple, t_ns: int, dt: float
             ) -> tuple[EstimatorState, tuple[float, ...]]:
    """The estimator's next state and the document's state x1..x8 from the measurements
    ``y = (gyro, accel_x, accel_z, theta_cb, x_fix, z_fix, fix_age)``."""
    gyro, ax, az, enc, x_fix, z_fix, age = y
    fix_t_ns = t_ns - round(age * 1e9)
    if not st.started:
        r, vv = cfg.fix_var, NOMINAL_VELOCITY_STD_M_S ** 2
        st = EstimatorState(True, 0.0, enc, 0.0, Axis(x_fix, 0.0, r, 0.0, vv),
                            Axis(z_fix, 0.0, r, 0.0, vv), fix_t_ns)
    else:
        theta_b = st.theta_b + gyro * dt
        k0, k1 = cfg.joint_gain
        th = st.theta_cb + st.omega_cb * dt
        e = enc - th
        sb, cb = math.sin(theta_b), math.cos(theta_b)
        xa = predict(st.x, cb * ax + sb * az, dt, cfg.accel_var)
        za = predict(st.z, -sb * ax + cb * az - cfg.g, dt, cfg.accel_var)
        last = st.last_fix_t_ns
        if fix_t_ns > last:
            xa, za, last = correct(xa, x_fix, cfg.fix_var), correct(za, z_fix, cfg.fix_var), \
                fix_t_ns
        st = EstimatorState(True, theta_b, th + k0 * e, st.omega_cb + k1 * e, xa, za, last)
    th_b, w_b = st.theta_b, gyro
    th_c, w_c = th_b + st.theta_cb, gyro + st.omega_cb
    sb, cb, sc, cc = math.sin(th_b), math.cos(th_b), math.sin(th_c), math.cos(th_c)
    l12, l2 = cfg.l12, cfg.l2
    x_c = st.x.p + l2 * cc - l12 * sb
    vx_c = st.x.v - l2 * sc * w_c - l12 * cb * w_b
    z_c = st.z.p - l2 * sc - l12 * cb
    vz_c = st.z.v - l2 * cc * w_c + l12 * sb * w_b
    return st, (th_b, w_b, th_c, w_c, x_c, vx_c, z_c, vz_c)


def mix(f: float, tau_b: float, tau_cb: float, model: TpvtolModel, f_max: float,
        tau_max: float) -> tuple[tuple[float, float, float], bool]:
    """(f1, f2, tau_CB) for the thrust and the two torques, and whether any was limited.
    The thrust is kept (within 0 .. 2 f_max) and the body torque limited to what it leaves
    the rotors (each within 0 .. f_max): ``|tau_B| <= l min(f, 2 f_max - f)``."""
    fc = min(max(f, 0.0), 2.0 * f_max)
    lim = model.arm * min(fc, 2.0 * f_max - fc)
    tb = min(max(tau_b, -lim), lim)
    tc = min(max(tau_cb, -tau_max), tau_max)
    d = tb / model.arm
    return (0.5 * (fc - d), 0.5 * (fc + d), tc), (fc != f or tb != tau_b or tc != tau_cb)


def unmixed(f: float, tau_b: float, tau_cb: float, model: TpvtolModel
            ) -> tuple[float, float, float]:
    """(f1, f2, tau_CB) before any limit."""
    d = tau_b / model.arm
    return 0.5 * (f - d), 0.5 * (f + d), tau_cb


def hover(model: TpvtolModel, theta_cb: float = 0.0) -> tuple[float, float, float]:
    """The commands that hold the model level and at rest (eq. 15)."""
    f = model.m * model.g
    tau_cb = -model.a4 * f * math.cos(theta_cb)
    return unmixed(f, tau_cb, tau_cb, model)
