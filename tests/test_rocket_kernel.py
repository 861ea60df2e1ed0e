"""The rocket kernel's functions one at a time, on numbers worked by hand.

The flights of ``test_plant.py`` hold the kernel to the thesis's figures; these hold each piece
where those flights do not go (they climb vertically, never at a fixed condition, never with a
transfer-function roll channel and a fin): a table's points and ends, every force off, on and
at the end of the rail, the four Runge-Kutta stages, a servo exactly at its dead band. Mutation
testing measures what they catch (``docs/testing.md``)."""

from __future__ import annotations

import numpy as np
import pytest

from plant_server.vehicles import _rocket_kernel as kn

# --- interp --------------------------------------------------------------------------------

XS = np.array([0.0, 1.0, 3.0, 4.0])
YS = np.array([10.0, 20.0, 0.2, 0.9])


@pytest.mark.parametrize("x, y", [
    (-1.0, 10.0),  # held before the first point
    (0.0, 10.0),
    (0.5, 15.0),  # the first interval
    (1.0, 20.0),
    (2.0, 10.1),  # an inner interval
    (3.5, 0.55),  # the last interval
    (9.0, 0.9),  # held beyond the last point
])
def test_interp_is_linear_between_the_points_and_held_beyond_them(x, y):
    assert kn.interp(XS, YS, x) == pytest.approx(y, rel=1e-12)


def test_interp_at_a_point_of_the_table_is_its_value_exactly():
    """Not the interval below it interpolated to its end: 20 + (0.2 - 20) is not 0.2 in
    floating point, nor 0.2 + (0.9 - 0.2) 0.9."""
    assert 20.0 + (0.2 - 20.0) != 0.2 and 0.2 + (0.9 - 0.2) != 0.9
    assert kn.interp(XS, YS, 3.0) == 0.2
    assert kn.interp(XS, YS, 4.0) == 0.9


# --- atmosphere ----------------------------------------------------------------------------


def test_the_exponential_atmosphere_scales_pressure_and_density_alike():
    k = np.zeros(kn.N_PARAM)
    k[kn.K_ATM_EXP], k[kn.K_SCALE_H] = 1.0, 7000.0
    k[kn.K_P0], k[kn.K_RHO0], k[kn.K_SOUND] = 101325.0, 1.225, 340.0
    p, rho, a = kn.atmosphere(7000.0, k, np.zeros((1, 4)))
    assert (p, rho, a) == pytest.approx((101325.0 / np.e, 1.225 / np.e, 340.0), rel=1e-12)
    assert kn.atmosphere(-50.0, k, np.zeros((1, 4)))[:2] == (101325.0, 1.225)  # not below 0 m


# --- tf_output -----------------------------------------------------------------------------


def test_the_transfer_functions_output_is_d_u_plus_every_state_weighted():
    y = np.arange(1.0, kn.N_STATE + 1.0)  # every state its own value
    y[kn.Y_Z0:kn.Y_Z0 + kn.TF_MAX_ORDER] = (1.0, 2.0, 3.0, 4.0)
    c = np.array([0.5, -1.0, 2.0, 0.25])
    assert kn.tf_output(y, 2.0, c, 3.0) == 3.0 * 2.0 + 0.5 - 2.0 + 6.0 + 1.0


# --- servo_step ----------------------------------------------------------------------------


def _servo(alpha=1.0, rate=0.0, deadband=0.0, jam=0.0):
    k = np.zeros(kn.N_PARAM)
    k[kn.K_SERVO_ALPHA], k[kn.K_SERVO_RATE] = alpha, rate
    k[kn.K_SERVO_DEADBAND], k[kn.K_SERVO_JAM] = deadband, jam
    return k


def test_a_servo_exactly_at_its_dead_band_does_not_move():
    k = _servo(deadband=0.25)
    assert kn.servo_step(0.0, 0.25, 0.001, k) == 0.0
    assert kn.servo_step(0.0, -0.25, 0.001, k) == 0.0
    assert kn.servo_step(0.0, 0.5, 0.001, k) == 0.5


def test_a_rate_limit_below_one_radian_a_second_limits_both_ways():
    k = _servo(rate=0.5)
    assert kn.servo_step(0.0, 1.0, 0.01, k) == pytest.approx(0.005, rel=1e-12)
    assert kn.servo_step(0.0, -1.0, 0.01, k) == pytest.approx(-0.005, rel=1e-12)
    assert kn.servo_step(0.0, 0.002, 0.01, k) == 0.002  # within the limit: all of the way


def test_the_servo_lag_moves_a_fraction_of_the_error_and_a_jam_holds():
    assert kn.servo_step(0.1, 0.5, 0.001, _servo(alpha=0.25)) == pytest.approx(0.2, rel=1e-12)
    assert kn.servo_step(0.1, 0.5, 0.001, _servo(jam=1.0)) == 0.1


# --- derivs --------------------------------------------------------------------------------
# A made-up rocket in the exponential atmosphere, each force written again from its equation.

CURVE_T, CURVE_F = np.array([0.0, 0.5, 1.0]), np.array([0.0, 1.6, 0.0])
MACH, CD = np.array([0.0, 1.0, 2.0]), np.array([0.4, 0.6, 0.5])
NO_LAYERS = np.zeros((2, 4))
G = kn.G


# a transfer-function roll channel: its fields of k, and (A, B, C)
TF_FIELDS = dict(ROLL_TF=1.0, TF_D=0.7, TF_INPUT=2.5, TF_DIST=0.01,
                 N_ACTIVE=kn.Y_Z0 + kn.TF_MAX_ORDER)


def _tf_channel(seed=3):
    rng = np.random.default_rng(seed)
    n = kn.TF_MAX_ORDER
    return -np.eye(n) * 5.0 + rng.normal(size=(n, n)) * 0.1, rng.normal(size=n), rng.normal(size=n)


def _k(**fields):
    """The made-up rocket's parameters; its servo where it is told at once."""
    k = np.zeros(kn.N_PARAM)
    values = dict(WET=6.0, DRY=5.0, BURN=1.0, EXIT_AREA=1e-3, REF_AREA=0.01, RAIL=3.0,
                  RADIUS=0.05, DAMPING=0.02, CONTROL=0.001, MISALIGN=1e-4, ATM_EXP=1.0,
                  RHO0=1.2, SCALE_H=8000.0, P0=100000.0, SOUND=340.0, SERVO_ALPHA=1.0,
                  N_ACTIVE=kn.Y_Z0)
    values.update(fields)
    for name, v in values.items():
        k[getattr(kn, "K_" + name)] = v
    return k


def _y(h=1000.0, v=50.0, gamma=1.2, p=0.3, rail=10.0, phi=0.1, x=5.0):
    y = np.zeros(kn.N_STATE)
    y[kn.Y_X], y[kn.Y_H], y[kn.Y_V], y[kn.Y_GAMMA] = x, h, v, gamma
    y[kn.Y_PHI], y[kn.Y_P], y[kn.Y_RAIL] = phi, p, rail
    return y


def _no_tf():
    n = kn.TF_MAX_ORDER
    return np.zeros((n, n)), np.zeros(n), np.zeros(n)


def _derivs(t, y, fin, k, curve_t=CURVE_T, curve_f=CURVE_F, tf=None):
    dy, out = np.full(kn.N_STATE, np.nan), np.full(kn.N_OUT, np.nan)
    kn.derivs(t, y, fin, k, curve_t, curve_f, MACH, CD, NO_LAYERS, *(tf or _no_tf()), dy, out)
    return dy, out


def _advance(y, t0_ns, steps, fin, k, tf=None):
    """``steps`` steps of 1 ms from ``t0_ns``; the outputs."""
    out, scratch = np.zeros(kn.N_OUT), np.zeros((5, kn.N_STATE))
    kn.advance(y, t0_ns, 1_000_000, steps, fin, k, CURVE_T, CURVE_F, MACH, CD, NO_LAYERS,
               *(tf or _no_tf()), out, scratch)
    return out


def test_the_forces_and_rates_of_a_powered_climb_off_the_rail():
    """t = 0.25 s: a quarter of the burn gone, the motor at 0.8 N on the curve's first
    interval (below 1 N), the rocket off its rail at 50 m/s."""
    k, y, fin = _k(), _y(), 0.02
    dy, out = _derivs(0.25, y, fin, k)
    m = 6.0 - (6.0 - 5.0) * 0.25
    f = np.exp(-1000.0 / 8000.0)
    pres, rho = 100000.0 * f, 1.2 * f
    thrust = 0.8 + (kn.P_SL - pres) * 1e-3
    qbar = 0.5 * rho * 50.0**2
    mach = 50.0 / 340.0
    drag = qbar * 0.01 * (0.4 + 0.2 * mach)
    dv = (thrust - drag) / m - G * np.sin(1.2)
    dgamma = -(G / 50.0) * np.cos(1.2)
    moment = -rho * 50.0 * 0.02 * 0.3 + qbar * (0.001 * fin + 1e-4)
    assert list(out[:kn.O_APOGEE]) == pytest.approx(
        [dv, dgamma, m, thrust, drag, qbar, mach], rel=1e-12)
    assert out[kn.O_APOGEE] != out[kn.O_APOGEE]  # not the derivatives' to write
    want = np.zeros(kn.N_STATE)
    want[kn.Y_X], want[kn.Y_H] = 50.0 * np.cos(1.2), 50.0 * np.sin(1.2)
    want[kn.Y_V], want[kn.Y_GAMMA], want[kn.Y_PHI] = dv, dgamma, 0.3
    want[kn.Y_P] = moment / (0.5 * m * 0.05**2)
    assert list(dy[:kn.Y_Z0]) == pytest.approx(list(want[:kn.Y_Z0]), rel=1e-12, abs=1e-15)


def test_after_burnout_the_mass_is_the_dry_mass_and_there_is_no_thrust():
    dy, out = _derivs(2.0, _y(), 0.0, _k())
    assert out[kn.O_MASS] == 5.0
    assert out[kn.O_THRUST] == 0.0  # not even the nozzle's back pressure


def test_the_motor_burns_inside_its_curves_times_only():
    """A curve that starts at full thrust (an .eng file may) gives none at exactly its first
    time, and the whole curve value just after it."""
    curve_f = np.array([2.0, 1.6, 0.0])
    at_start = _derivs(0.0, _y(), 0.0, _k(), curve_f=curve_f)[1]
    just_after = _derivs(1e-9, _y(), 0.0, _k(), curve_f=curve_f)[1]
    assert at_start[kn.O_THRUST] == 0.0
    assert just_after[kn.O_THRUST] > 2.0 - 1e-6


def test_on_the_rail_the_path_is_held_and_the_pad_carries_the_weight():
    k = _k()
    dy, out = _derivs(0.25, _y(v=0.0, gamma=np.pi / 2, rail=1.0), 0.0, k)
    assert dy[kn.Y_V] == 0.0 and out[kn.O_DV] == 0.0  # 0.9 N does not lift 5.75 kg
    assert dy[kn.Y_GAMMA] == 0.0 and dy[kn.Y_RAIL] == 0.0
    dy, out = _derivs(0.25, _y(v=20.0, gamma=1.4, rail=1.0), 0.0, k)
    assert dy[kn.Y_GAMMA] == 0.0 and dy[kn.Y_RAIL] == 20.0
    assert dy[kn.Y_V] < 0.0  # moving up the rail, slowing: not held at zero
    dy, out = _derivs(0.25, _y(v=0.5, gamma=1.4, rail=1.0), 0.0, k)
    assert dy[kn.Y_V] < 0.0  # slowly up the rail, slowing: not held either
    dy, out = _derivs(0.25, _y(v=20.0, gamma=1.4, rail=3.0), 0.0, k)  # the rail's end
    assert dy[kn.Y_RAIL] == 0.0 and dy[kn.Y_GAMMA] == pytest.approx(-(G / 20.0) * np.cos(1.4))


def test_on_the_pad_a_thrust_just_above_the_weight_lifts_it():
    m = 5.75
    back = (kn.P_SL - 100000.0) * 1e-3
    t_sl = m * (G + 0.5) - back  # 0.5 m/s^2 up the rail
    curve_f = np.array([0.0, 2.0 * t_sl, 0.0])
    dy, out = _derivs(0.25, _y(h=0.0, v=0.0, gamma=np.pi / 2, rail=0.0), 0.0, _k(),
                      curve_f=curve_f)
    assert dy[kn.Y_V] == pytest.approx(0.5, rel=1e-9)


def test_off_the_rail_a_path_turns_under_gravity_only_while_moving():
    dy, _ = _derivs(2.0, _y(v=0.5, gamma=1.0), 0.0, _k())
    assert dy[kn.Y_GAMMA] == pytest.approx(-(G / 0.5) * np.cos(1.0), rel=1e-12)
    for still in (0.0, 1e-6):
        dy, _ = _derivs(2.0, _y(v=still, gamma=1.0), 0.0, _k())
        assert dy[kn.Y_GAMMA] == 0.0


def test_a_fixed_condition_holds_mass_speed_and_qbar_and_moves_only_the_roll():
    k = _k(FIXED=1.0, FIX_MASS=5.5, FIX_SPEED=120.0, FIX_QBAR=9000.0)
    y, fin = _y(v=50.0), 0.02
    dy, out = _derivs(0.25, y, fin, k)  # in the middle of the burn: the condition decides
    rho = 2.0 * 9000.0 / 120.0**2
    mach = 120.0 / 340.0
    drag = 9000.0 * 0.01 * (0.4 + 0.2 * mach)
    moment = -rho * 120.0 * 0.02 * 0.3 + 9000.0 * (0.001 * fin + 1e-4)
    assert list(out[:kn.O_APOGEE]) == pytest.approx(
        [0.0, 0.0, 5.5, 0.0, drag, 9000.0, mach], rel=1e-12)
    want = np.zeros(kn.N_STATE)
    want[kn.Y_PHI], want[kn.Y_P] = 0.3, moment / (0.5 * 5.5 * 0.05**2)
    assert list(dy[:kn.Y_Z0]) == pytest.approx(list(want[:kn.Y_Z0]), rel=1e-12, abs=1e-15)


def test_a_transfer_function_roll_channel_drives_its_states_and_gives_the_roll_rate():
    n = kn.TF_MAX_ORDER
    a, b, c = _tf_channel(seed=7)
    y = _y()
    y[kn.Y_Z0:kn.Y_Z0 + n] = np.random.default_rng(8).normal(size=n)
    dy, _ = _derivs(0.25, y, 0.02, _k(**TF_FIELDS), tf=(a, b, c))
    u = (0.02 + 0.01) * 2.5
    z = y[kn.Y_Z0:kn.Y_Z0 + n]
    assert list(dy[kn.Y_Z0:]) == pytest.approx(list(a @ z + b * u), rel=1e-12)
    assert dy[kn.Y_PHI] == pytest.approx(0.7 * u + c @ z, rel=1e-12)
    assert dy[kn.Y_P] == 0.0 and dy[kn.Y_FIN] == 0.0


# --- advance -------------------------------------------------------------------------------


def test_four_stages_integrate_the_roll_at_a_fixed_condition_to_its_exact_solution():
    """At a fixed condition the roll is linear, p' = c - p / tau: p and phi have closed forms.
    Classical RK4 at h = dt / tau = 0.02 is within about 1e-10 of them after 4 tau; a second
    order scheme would be 1e-5 away."""
    k = _k(FIXED=1.0, FIX_MASS=5.5, FIX_SPEED=120.0, FIX_QBAR=9000.0)
    fin = 0.02
    rho, vel, q = 2.0 * 9000.0 / 120.0**2, 120.0, 9000.0
    inertia = 0.5 * 5.5 * 0.05**2
    k[kn.K_DAMPING] = inertia / (0.05 * rho * vel)  # tau = 0.05 s
    tau, c = 0.05, q * (0.001 * fin + 1e-4) / inertia
    pss = c * tau
    y = _y(p=0.0, phi=0.0)
    y[kn.Y_FIN] = fin
    _advance(y, 0, 200, fin, k)
    t = 0.2
    p = pss * (1.0 - np.exp(-t / tau))
    phi = pss * t - pss * tau * (1.0 - np.exp(-t / tau))
    assert y[kn.Y_P] == pytest.approx(p, rel=1e-9)
    assert y[kn.Y_PHI] == pytest.approx(phi, rel=1e-9)
    assert (y[kn.Y_H], y[kn.Y_V], y[kn.Y_RAIL]) == (1000.0, 50.0, 10.0)  # held


@pytest.mark.parametrize("channel", ["physics", "transfer function"])
def test_a_powered_climb_is_the_textbook_runge_kutta_of_its_derivatives(channel):
    """Four stages at t, t + dt/2 (twice) and t + dt, weighted 1, 2, 2, 1: a climb whose mass
    and thrust change with time, so that every stage's time and state matter; with a
    transfer-function roll channel, its states too, and the roll rate its output after each
    step."""
    fin, dt = 0.02, 1e-3
    k, tf = (_k(), None) if channel == "physics" else (_k(**TF_FIELDS), _tf_channel())
    active = int(k[kn.K_N_ACTIVE])
    y0 = _y(h=10.0, v=30.0, gamma=1.3)
    y0[kn.Y_FIN] = fin
    y0[kn.Y_Z0:] = (0.3, -0.2, 0.1, 0.05)
    y = y0.copy()
    out = _advance(y, 100_000_000, 50, fin, k, tf=tf)

    def f(t, state):
        return _derivs(t, np.concatenate([state, y0[active:]]), fin, k, tf=tf)[0][:active]

    want = y0[:active].copy()
    for i in range(50):
        t = 0.1 + i * dt
        k1 = f(t, want)
        k2 = f(t + dt / 2, want + dt / 2 * k1)
        k3 = f(t + dt / 2, want + dt / 2 * k2)
        k4 = f(t + dt, want + dt * k3)
        want = want + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if tf:
            want[kn.Y_P] = 0.7 * (fin + 0.01) * 2.5 + tf[2] @ want[kn.Y_Z0:]
    assert list(y[:active]) == pytest.approx(list(want), rel=1e-12, abs=1e-12)
    assert out[kn.O_APOGEE] == y[kn.Y_H]  # climbing: the highest is the last


def test_a_transfer_function_channel_sets_the_roll_rate_after_each_step():
    n = kn.TF_MAX_ORDER
    a, b, c = _tf_channel()
    k = _k(**TF_FIELDS)
    y = _y()
    y[kn.Y_FIN] = 0.02
    _advance(y, 100_000_000, 10, 0.02, k, tf=(a, b, c))
    z = y[kn.Y_Z0:kn.Y_Z0 + n]
    assert np.all(z != 0.0)
    assert y[kn.Y_P] == pytest.approx(0.7 * (0.02 + 0.01) * 2.5 + c @ z, rel=1e-12)


def test_the_rail_holds_a_rocket_that_would_slide_back_and_not_one_past_its_end():
    k = _k()
    on = _y(h=0.5, v=-0.1, gamma=np.pi / 2, rail=0.5)
    _advance(on, 2_000_000_000, 1, 0.0, k)  # after burnout: nothing holds it up but the rail
    assert on[kn.Y_V] == 0.0
    past = _y(h=3.0, v=-0.1, gamma=np.pi / 2, rail=3.0)
    _advance(past, 2_000_000_000, 1, 0.0, k)
    assert past[kn.Y_V] < -0.1


def test_the_apogee_is_the_highest_altitude_seen_not_the_last():
    k = _k()
    y = _y(h=100.0, v=5.0, gamma=0.5)  # after burnout, about to turn over
    out = _advance(y, 2_000_000_000, 2000, 0.0, k)
    assert y[kn.Y_GAMMA] < 0.0 and y[kn.Y_H] < out[kn.O_APOGEE]
    assert 100.0 < out[kn.O_APOGEE] < 101.0


# --- plan, compile -------------------------------------------------------------------------


def test_plan_compiles_once_the_steps_told_of_reach_the_mark(monkeypatch):
    asked = []
    monkeypatch.setattr(kn, "compile", lambda: asked.append(kn._planned))
    monkeypatch.setattr(kn, "_planned", 0)
    monkeypatch.setattr(kn, "COMPILE_AT_STEPS", 10)
    kn.plan(4)
    kn.plan(0)
    kn.plan(-5)  # nothing to subtract
    kn.plan(5)
    assert asked == []
    kn.plan(1)  # 10: the mark itself
    assert asked == [10]


def test_a_function_numba_cannot_cache_is_compiled_without_a_cache():
    """Code with no file to cache beside (here, made by exec) is compiled on every start
    rather than refused."""
    ns: dict = {}
    exec(compile("def f(x):\n    return 2.0 * x\n", "<generated>", "exec"), ns)
    fast = kn._jit(ns["f"])
    assert fast(3.0) == 6.0
