"""The plant's physics by behaviour, and its calibration against the thesis's flight."""

from __future__ import annotations

import dataclasses
import math

import pytest

from bridge.wire import scenario
from plant_server.vehicles import _rocket_kernel as kn
from plant_server.vehicles._rocket_plant import RocketPlant as Plant
from plant_server.vehicles._rocket_plant import roll_first_order


@pytest.fixture(scope="module")
def vanguard():
    return scenario.load("vanguard")


@pytest.fixture(scope="module")
def ideal(vanguard):
    """The Vanguard with perfect sensors and fins that are where they are told."""
    from plant_server.vehicles.rocket import Sensors, Servo

    return dataclasses.replace(vanguard, sensors=Sensors(), servo=Servo())


def _without_misalignment(sc):
    return dataclasses.replace(sc, roll=dataclasses.replace(sc.roll, misalignment=0.0))


def _fly_open_loop(sc, fin=0.0):
    pl = Plant(sc)
    rows = []
    while not pl.ended("apogee"):
        pl.advance((fin,), 10)
        rows.append(pl.truth())
    return pl, rows


@pytest.fixture(scope="module")
def flight(vanguard):
    return _fly_open_loop(vanguard)


def test_flight_reproduces_the_thesis_figures(flight):
    """SPEC section 1: 198.43 m/s and 23,372 Pa at burnout (3.39 s), apogee ~1,850 m at ~20 s."""
    pl, rows = flight
    fastest = max(rows, key=lambda r: r.speed_m_s)
    qmax = max(rows, key=lambda r: r.qbar_pa)
    top = max(rows, key=lambda r: r.altitude_m)
    burnout = max(r.t_ns for r in rows if r.thrust_n > 0) * 1e-9
    assert fastest.speed_m_s == pytest.approx(198.43, rel=0.03)
    assert qmax.qbar_pa == pytest.approx(23372, rel=0.05)
    assert qmax.t_ns * 1e-9 == pytest.approx(3.39, abs=0.05)
    assert burnout == pytest.approx(3.39, abs=0.02)
    assert top.altitude_m == pytest.approx(1850, rel=0.05)
    assert top.t_ns * 1e-9 == pytest.approx(20, abs=2)


def test_mass_falls_linearly_from_wet_to_dry(flight, vanguard):
    _, rows = flight
    v, tb = vanguard.vehicle, vanguard.motor.burn_time_s
    for r in rows[::50]:
        t = r.t_ns * 1e-9
        expect = v.wet_mass_kg - (v.wet_mass_kg - v.dry_mass_kg) * min(t / tb, 1.0)
        assert r.mass_kg == pytest.approx(expect, rel=1e-12)


def test_thrust_gains_with_altitude_from_back_pressure(flight, vanguard):
    pl, rows = flight
    r = next(r for r in rows if r.t_ns == 3_000_000_000)
    t_sl = pl.curve.thrust(3.0)
    assert r.thrust_n > t_sl
    assert (r.thrust_n - t_sl) / t_sl == pytest.approx(0.015, abs=0.01)  # thesis: about 1.5 %


def test_misalignment_spins_the_uncontrolled_rocket_up(flight):
    _, rows = flight
    assert abs(rows[-1].roll_rate_rad_s) > 20.0


def test_positive_fin_deflection_reads_as_negative_roll_rate(vanguard):
    pl = Plant(_without_misalignment(vanguard))
    pl.advance((0.0,), 1000)
    pl.advance((math.radians(5),), 200)
    assert pl.imu_sample().gyro[0] < -0.1


def test_roll_damping_opposes_the_roll_rate(vanguard):
    for p0 in (3.0, -3.0):
        sc = _without_misalignment(vanguard)
        sc = dataclasses.replace(sc, roll=dataclasses.replace(sc.roll, initial_roll_rate_rad_s=p0))
        pl = Plant(sc)
        pl.advance((0.0,), 3000)  # fast, dense air: the damping has something to work with
        p = pl.y[kn.Y_P]
        assert 0 < abs(p) < abs(p0) and math.copysign(1, p) == math.copysign(1, p0)


def test_fin_command_is_limited_to_the_fins_travel(ideal, vanguard):
    pl = Plant(ideal)
    pl.advance((1.0,), 1)
    assert pl.fin_cmd_rad == 1.0
    assert pl.fin_pos_rad == pytest.approx(vanguard.fins.max_deflection_rad)


def test_the_roll_responds_to_where_the_fins_are_not_to_the_command(vanguard, ideal):
    """The Vanguard's servos lag and are speed-limited, so a square wave of commands leaves
    the fins well behind. A second plant whose ideal fins are put, step by step, exactly where
    the first one's servo had them, rolls the same: the roll sees the position only."""
    real, shadow = Plant(vanguard), Plant(ideal)
    real.advance((0.0,), 2000)
    shadow.advance((0.0,), 2000)
    assert shadow.truth().roll_rate_rad_s == real.truth().roll_rate_rad_s
    lag = 0.0
    for k in range(600):  # 1 ms steps, the command flipping every 50 ms
        cmd = math.radians(8.0 if (k // 50) % 2 == 0 else -8.0)
        real.advance((cmd,), 1)
        shadow.advance((real.fin_pos_rad,), 1)
        lag = max(lag, abs(cmd - real.fin_pos_rad))
        assert shadow.y[kn.Y_P] == pytest.approx(real.y[kn.Y_P], rel=1e-9, abs=1e-12)
    assert lag > math.radians(8.0)  # the fins were far from the command
    assert real.truth().fin_cmd_rad != real.truth().fin_pos_rad


def test_same_inputs_give_the_same_trajectory_bit_for_bit(vanguard):
    a, b = Plant(vanguard), Plant(vanguard)
    for k in range(300):
        fin = 0.1 * math.sin(k / 7)
        a.advance((fin,), 10)
        b.advance((fin,), 10)
    assert a.truth() == b.truth()


def test_imu_gyro_is_the_true_roll_rate_and_time_is_exact(ideal):
    pl = Plant(ideal)
    pl.advance((0.0,), 2500)
    s, t = pl.imu_sample(), pl.truth()
    assert s.gyro[0] == t.roll_rate_rad_s
    assert s.t_ns == t.t_ns == 2_500_000_000
    assert s.baro_alt_m == t.altitude_m


# Thesis table 4.2: (mass kg, speed m/s, qbar Pa) -> (A for a 5 deg step, tau s)
TABLE_4_2 = [
    ((5.669, 69.94, 2983), (3150, 305)),
    ((5.0, 198.4, 23372), (8960, 97)),
    ((5.0, 160.0, 14517), (7230, 127)),
    ((5.0, 99.7, 5319), (4500, 216)),
    ((5.0, 70.0, 2561), (3157, 314)),
    ((5.0, 19.47, 194), (870, 1150)),
]


@pytest.mark.parametrize(("point", "published"), TABLE_4_2)
def test_roll_model_reproduces_the_thesis_table_4_2(vanguard, point, published):
    gain_per_rad, tau = roll_first_order(vanguard, *point)
    a_5deg = abs(gain_per_rad) * math.radians(5)
    assert a_5deg == pytest.approx(published[0], rel=0.015)
    assert tau == pytest.approx(published[1], rel=0.015)


def test_the_ksp_atmosphere_is_the_thesis_s_exponential():
    """SPEC section 2: rho = 1.225 exp(-h / 7000) in KSP. Every truth record of a KSP climb
    has the dynamic pressure that density gives at its altitude and speed."""
    pl = Plant(scenario.load("ksp"))
    checked = 0
    while pl.truth().altitude_m < 3000.0 and pl.t_ns < 60_000_000_000:
        pl.advance((0.0,), 100)
        t = pl.truth()
        rho = 1.225 * math.exp(-max(t.altitude_m, 0.0) / 7000.0)
        assert t.qbar_pa == pytest.approx(0.5 * rho * t.speed_m_s ** 2, rel=1e-9)
        checked += t.altitude_m > 1000.0
    assert checked > 5  # high enough for the scale height to matter (15 % at 1 km)


def test_kernel_integrates_the_same_roll_equation_as_the_first_order_model(vanguard):
    """At a fixed condition the kernel's dp/dt must be (A delta - p) / tau."""
    import numpy as np

    mass, speed, qbar = 5.0, 160.0, 14517.0
    gain, tau = roll_first_order(vanguard, mass, speed, qbar)
    pl = Plant(_without_misalignment(vanguard))
    pl.k[kn.K_WET] = pl.k[kn.K_DRY] = mass
    # find the altitude whose ISA density gives this qbar at this speed
    rho = 2 * qbar / speed**2
    lo, hi = 0.0, 5000.0
    for _ in range(60):
        mid = (lo + hi) / 2
        _, r, _ = kn.air(mid, pl.layers)
        lo, hi = (mid, hi) if r > rho else (lo, mid)
    y = np.zeros(kn.N_STATE)
    y[kn.Y_H], y[kn.Y_V], y[kn.Y_GAMMA], y[kn.Y_P] = lo, speed, 1.0, 2.0
    y[kn.Y_RAIL] = 100.0
    dy, out = np.zeros(kn.N_STATE), np.zeros(kn.N_OUT)
    delta = 0.05
    kn.derivs(10.0, y, delta, pl.k, pl.curve_t, pl.curve_f, pl.mach_tab, pl.cd_tab, pl.layers,
              pl.tfa, pl.tfb, pl.tfc, dy, out)
    assert dy[kn.Y_P] == pytest.approx((gain * delta - 2.0) / tau, rel=1e-6)


@pytest.mark.parametrize("num, den", [
    ([1.0], [1.0, 2.0]),
    ([0.6, -2.1], [2.0, 3.0, 7.5]),
    ([3.0, 0.0, 1.0], [1.0, 0.4, 2.0, 0.5]),
    ([1e-15, 2.0], [1.0, 1.0, 1.0]),  # a numerator's near-zero lead is dropped, as scipy does
    ([0.0, 0.0, 0.5, 1.0], [4.0, 1.0, 3.0, 2.0, 1.0]),
])
def test_the_transfer_functions_state_space_is_scipys_tf2ss_to_the_bit(num, den):
    import warnings

    import numpy as np
    from scipy.signal import tf2ss

    from plant_server.vehicles._rocket_plant import controller_canonical

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy's BadCoefficients on a near-zero lead
        expected = tf2ss(num, den)
    for ours, theirs in zip(controller_canonical(num, den), expected, strict=True):
        assert ours.shape == theirs.shape and np.array_equal(ours, theirs)


def test_the_ksp_plant_takes_its_roll_model_without_scipy_signal():
    """scipy.signal's import is about 3 s of a plant's start; a fresh process builds the KSP
    plant (its roll a transfer function) without it, from the same matrices tf2ss gives."""
    from sitl_helpers import fresh_python

    code = ("import sys\nimport numpy as np\nfrom bridge.wire import scenario\n"
            "from plant_server.vehicles._rocket_plant import RocketPlant\n"
            "p = RocketPlant(scenario.load('ksp'))\n"
            "print(sorted(m for m in ('scipy.signal', 'scipy.stats') if m in sys.modules))\n"
            "print(repr(np.concatenate([p.tfa.ravel(), p.tfb, p.tfc]).tolist()))\n")
    imported, matrices = fresh_python(code).splitlines()
    assert imported == "[]"
    import numpy as np
    from scipy.signal import tf2ss

    tf = scenario.load("ksp").roll_tf
    a, b, c, _ = tf2ss(tf.num, tf.den)
    n = len(a)
    ta, tb, tc = (np.zeros((kn.TF_MAX_ORDER, kn.TF_MAX_ORDER)), np.zeros(kn.TF_MAX_ORDER),
                  np.zeros(kn.TF_MAX_ORDER))
    ta[:n, :n], tb[:n], tc[:n] = a, b[:, 0], c[0]
    assert eval(matrices) == np.concatenate([ta.ravel(), tb, tc]).tolist()


def test_trajectory_does_not_depend_on_how_the_flight_is_cut_into_steps(vanguard):
    whole, pieces = Plant(vanguard), Plant(vanguard)
    for _ in range(200):
        whole.advance((0.05,), 10)
        for _ in range(10):
            pieces.advance((0.05,), 1)
    assert whole.truth() == pieces.truth()


# --- [motor] scale and [aero] drag_scale: the knobs a dispersed campaign turns ---------------


def _scaled(sc, motor: float = 1.0, drag: float = 1.0):
    return dataclasses.replace(sc, motor=dataclasses.replace(sc.motor, scale=motor),
                               aero=dataclasses.replace(sc.aero, drag_scale=drag))


def test_motor_scale_multiplies_the_thrust_curve(vanguard):
    from plant_server.motor import read_eng

    curve = read_eng(vanguard.motor.thrust_curve)
    pl = Plant(_scaled(vanguard, motor=1.07))
    pl.advance((0.0,), 150)  # 0.15 s: on the rail, half a metre up
    t = pl.truth()
    pressure = kn.air(t.altitude_m, pl.layers)[0]
    back = (kn.P_SL - pressure) * vanguard.motor.nozzle_exit_area_m2  # not scaled: the nozzle's
    assert t.thrust_n == pytest.approx(1.07 * curve.thrust(t.t_ns * 1e-9) + back, rel=1e-9)
    _, nominal = _fly_open_loop(vanguard)
    _, stronger = _fly_open_loop(_scaled(vanguard, motor=1.07))
    assert max(r.altitude_m for r in stronger) > max(r.altitude_m for r in nominal) + 50


def test_drag_scale_multiplies_every_drag_coefficient(vanguard):
    from plant_server.aero import read_drag_table

    table = read_drag_table(vanguard.aero.drag_table)
    pl = Plant(_scaled(vanguard, drag=0.9))
    pl.advance((0.0,), 2000)
    t = pl.truth()
    cd = t.drag_n / (t.qbar_pa * vanguard.vehicle.reference_area_m2)
    assert cd == pytest.approx(0.9 * table(t.mach), rel=1e-9)


def test_scales_of_one_leave_the_flight_bit_for_bit_as_it_was(vanguard):
    a, b = Plant(vanguard), Plant(_scaled(vanguard, motor=1.0, drag=1.0))
    for k in range(400):
        fin = 0.1 * math.sin(k / 7)
        a.advance((fin,), 10)
        b.advance((fin,), 10)
    assert a.truth() == b.truth()
    assert (a.curve_f == b.curve_f).all() and (a.cd_tab == b.cd_tab).all()


@pytest.mark.parametrize(("path", "value", "why"), [("motor.scale", 0.0, "must be positive"),
                                                    ("aero.drag_scale", -0.1,
                                                     "must not be negative")])
def test_scales_out_of_range_are_refused_by_name(path, value, why):
    with pytest.raises(scenario.ScenarioError, match=rf"\[{path.split('.')[0]}\] "
                                                      rf"{path.split('.')[1]}: {why}"):
        scenario.load("vanguard", [f"{path}={value}"])


# --- the state-space plant's parts: RK4, the actuators, StatePlant ---------------------------


def test_rk4_is_exact_to_fourth_order_and_takes_the_stage_times():
    from plant_server.plant import rk4

    # dx/dt = t^3: RK4 integrates a cubic in t exactly; the stages' times are t, t+h, t+dt
    x = rk4(lambda t, x, u, p: (t ** 3,), 1.0, (0.0,), (), None, 0.5)
    assert x[0] == pytest.approx((1.5 ** 4 - 1.0) / 4, rel=1e-14)
    # dx/dt = x: one step is the exponential's series to dt^4 / 24
    dt = 0.1
    x = rk4(lambda t, x, u, p: (x[0],), 0.0, (2.0,), (), None, dt)
    assert x[0] == pytest.approx(2.0 * (1 + dt + dt ** 2 / 2 + dt ** 3 / 6 + dt ** 4 / 24),
                                 rel=1e-15)
    # a double integrator with its input and parameters: position, velocity
    x = rk4(lambda t, x, u, p: (x[1], p["k"] * u[0]), 0.0, (1.0, 2.0), (3.0,), {"k": 2.0}, 0.5)
    assert x == pytest.approx((1.0 + 2.0 * 0.5 + 6.0 * 0.125, 2.0 + 6.0 * 0.5), rel=1e-15)


def _actuators(limits=(1.0,), rates=(0.0,), taus=(0.0,), step_s=0.01):
    from plant_server.plant import Actuators

    return Actuators(limits, rates, taus, step_s)


def test_actuator_commands_are_limited_and_a_bad_one_is_neutral():
    a = _actuators(limits=(1.0, 2.0), rates=(0.0, 0.0), taus=(0.0, 0.0))
    a.set((5.0, -5.0))
    assert a.command == (1.0, -2.0)
    a.set((math.nan, math.inf))
    assert a.command == (0.0, 0.0)
    a.set((-0.5, 1.5))
    assert a.command == (-0.5, 1.5) and a.step() == (-0.5, 1.5)  # no lag: there at once
    with pytest.raises(ValueError, match=r"^expected 2 commands, got 1$"):
        a.set((0.0,))
    fresh = _actuators(limits=(1.0, 2.0), rates=(0.0, 0.0), taus=(0.0, 0.0))
    assert fresh.command == (0.0, 0.0) and fresh.step() == (0.0, 0.0)  # neutral until set
    assert (fresh.jammed, fresh.slow) == (False, 1.0)


def test_an_actuator_with_no_rate_limit_and_no_fault_moves_any_distance_in_a_step():
    a = _actuators(limits=(50.0,), step_s=0.001)
    a.set((20.0,))
    assert a.step() == (20.0,)  # not the 1 unit per step a slowed one would be held to


def test_an_actuator_lags_as_a_first_order_system():
    a = _actuators(taus=(0.1,), step_s=0.01)
    alpha = 1.0 - math.exp(-0.1)
    assert a.alpha == (pytest.approx(alpha, rel=1e-15),)
    a.set((1.0,))
    assert a.step() == (pytest.approx(alpha, rel=1e-15),)
    assert a.step() == (pytest.approx(alpha + (1 - alpha) * alpha, rel=1e-15),)
    for _ in range(8):
        a.step()
    assert a.position[0] == pytest.approx(1.0 - math.exp(-1.0), rel=1e-12)


def test_an_actuators_rate_limit_and_the_slow_and_jam_faults():
    a = _actuators(rates=(5.0,), step_s=0.01)  # 0.05 per step at most
    a.set((1.0,))
    assert a.step() == (pytest.approx(0.05),)
    a.set((-1.0,))
    assert a.step() == (pytest.approx(0.0),)
    a.slow = 0.2  # the slow fault: a fifth of the rate
    assert a.step() == (pytest.approx(-0.01),)
    free = _actuators(step_s=0.001)
    free.slow = 0.5  # no rate limit: slowed from 1000 units/s, 0.5 per step
    free.set((1.0,))
    assert free.step() == (pytest.approx(0.5),)
    free.jammed = True
    free.set((-1.0,))
    assert free.step() == (pytest.approx(0.5),) and free.position == (pytest.approx(0.5),)


def test_actuator_faults_come_from_the_schedule():
    from bridge.wire.scenario import parse_fault
    from plant_server.faults import FaultSchedule

    a = _actuators()
    s = FaultSchedule((parse_fault("drive:slow@0+1=0.2"), parse_fault("drive:jam@2")))
    s.update(0)
    a.apply_faults(s, "drive")
    assert (a.slow, a.jammed) == (0.2, False)
    a.apply_faults(s, "motor")  # another target's
    assert (a.slow, a.jammed) == (1.0, False)
    s.update(2_000_000_000)
    a.apply_faults(s, "drive")
    assert (a.slow, a.jammed) == (1.0, True)


def _state_plant(faults=(), ends=None, sample_fields=None, max_time_s=1.0):
    from types import SimpleNamespace

    from bridge.wire.scenario import parse_fault
    from plant_server.plant import StatePlant
    from plant_server.sensors import Channel, ChannelConfig

    sc = SimpleNamespace(timing=SimpleNamespace(physics_step_ns=1_000_000, max_time_s=max_time_s),
                         faults=tuple(parse_fault(f) for f in faults))
    ch = Channel("x", ChannelConfig(), None, 0.01)
    sensors = {"x": (ch, lambda t, x, pos: x[0] + 10.0 * t + 100.0 * pos[0])}
    return StatePlant(sc, lambda t, x, u, p: (t * p["k"], u[0]), {"k": 2.0}, (0, 0),
                      _actuators(step_s=0.001), "drive", sensors, dict, dict,
                      lambda pl: {"x": pl.x[0], "v": pl.x[1]}, ends, sample_fields)


def test_a_state_plant_integrates_its_steps_with_the_commands_held():
    pl = _state_plant()
    assert pl.x == (0.0, 0.0) and type(pl.x[0]) is float
    pl.advance((0.5,), 100)
    assert pl.t_ns == 100_000_000 and pl.t_s == pytest.approx(0.1)
    # dx0/dt = 2 t from t = 0: t^2 (each step's own time); dx1/dt = the position held, 0.5
    assert pl.x == pytest.approx((0.01, 0.05), rel=1e-12)
    pl.advance((1.0,), 100)
    assert pl.x == pytest.approx((0.04, 0.15), rel=1e-12)


def test_a_state_plants_samples_and_truth():
    pl = _state_plant(sample_fields=lambda p: {"clock": p.t_s})
    pl.advance((0.5,), 100)
    assert pl.read_sensors(pl.sensors) == {"x": pytest.approx(0.01 + 1.0 + 50.0)}
    assert pl.sample() == {"seq": 0, "t_ns": 100_000_000, "x": pytest.approx(51.01),
                           "clock": pytest.approx(0.1)}
    assert pl.sample()["seq"] == 1 and pl.sample_seq == 2
    assert pl.truth() == {"seq": 0, "t_ns": 100_000_000, "x": pytest.approx(0.01),
                          "v": pytest.approx(0.05)}
    assert pl.truth()["seq"] == 1 and pl.truth()["seq"] == 2
    assert "clock" not in _state_plant().sample()


def test_a_state_plants_sensors_are_read_through_their_faults():
    pl = _state_plant(faults=("x:off@0.05",))
    pl.advance((0.5,), 60)
    assert pl.read_sensors(pl.sensors)["x"] != 0.0  # the fault is not in force until updated
    pl.update_faults()
    assert pl.read_sensors(pl.sensors) == {"x": 0.0}
    assert pl.sample()["x"] == 0.0  # a fault in force that is not a drop keeps the sample


def test_a_dropped_sample_still_counts():
    pl = _state_plant(faults=("sample:drop@0.05+0.05",))
    assert pl.update_faults() == []  # nothing due at t = 0
    pl.advance((0.0,), 50)
    (event,) = pl.update_faults()
    assert (event.target, event.kind, event.phase) == ("sample", "drop", "start")
    assert pl.sample() is None and pl.sample_seq == 1
    pl.advance((0.0,), 50)
    pl.update_faults()
    assert pl.sample()["seq"] == 1


def test_an_actuator_fault_reaches_the_actuators_when_it_starts():
    pl = _state_plant(faults=("drive:jam@0.01",))
    pl.advance((1.0,), 5)
    pl.update_faults()
    assert not pl.actuators.jammed
    pl.advance((1.0,), 5)
    pl.update_faults()
    assert pl.actuators.jammed
    pl.advance((-1.0,), 5)
    assert pl.actuators.position == (1.0,)


def test_a_state_plant_ends_at_max_time_or_its_own_end():
    pl = _state_plant(max_time_s=0.01)
    pl.advance((0.0,), 9)
    assert pl.ended("x") is None
    pl.advance((0.0,), 1)
    assert pl.ended("x") == "max_time"
    mine = _state_plant(ends=lambda p, until: until if p.x[1] > 0.002 else None)
    mine.advance((1.0,), 2)
    assert mine.ended("moved") is None
    mine.advance((1.0,), 1)
    assert mine.ended("moved") == "moved"


def test_the_plant_interfaces_defaults():
    pl = _state_plant()
    assert pl.events() == [] and pl.stats() == {}
    from plant_server.plant import Plant

    assert Plant.update_faults(pl) == []
