"""Sensor and servo models by behaviour: what the flight computer would read, and where the
fins actually are."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bridge.wire import scenario
from bridge.wire.units import mounting
from flightsw.core import make_config
from flightsw.laws.roll import roll_rate_of
from plant_server.sensors import Inertial
from plant_server.vehicles._rocket_plant import RocketPlant as Plant
from plant_server.vehicles.rocket import ImuSample, InertialSensor, Sensors


@pytest.fixture(scope="module")
def vanguard():
    return scenario.load("vanguard")


def _gyro(**kw) -> Inertial:
    return Inertial(InertialSensor(unit=kw.pop("unit", "rad/s"), **kw),
                    np.random.default_rng(7), 0.01)


def test_ideal_gyro_reads_the_truth():
    assert _gyro().read((0.1, -0.2, 0.3)) == (0.1, -0.2, 0.3)


def test_deg_per_second_gyro_reports_degrees():
    r = _gyro(unit="deg/s").read((1.0, 0.0, 0.0))
    assert r[0] == pytest.approx(math.degrees(1.0))


def test_mounting_maps_axes_with_signs():
    g = _gyro(axes=["-y", "+z", "-x"])
    assert g.read((1.0, 2.0, 3.0)) == (-2.0, 3.0, -1.0)
    assert mounting(["+z", "-x", "+y"]) == ((2, 1.0), (0, -1.0), (1, 1.0))


def test_scale_bias_range_and_quantisation_in_that_order():
    g = _gyro(scale_error=0.1, bias=0.05, range=2.0, resolution=0.1)
    r = g.read((1.0, 5.0, -0.03))
    assert r[0] == pytest.approx(1.2)  # 1.1 + 0.05 = 1.15 -> nearest 0.1 step
    assert r[1] == pytest.approx(2.0)  # clipped at the range
    assert r[2] == pytest.approx(0.0)  # -0.033 + 0.05 = 0.017 -> 0.0


def test_noise_has_the_configured_sigma_and_is_reproducible():
    a, b = _gyro(noise_std=0.2), _gyro(noise_std=0.2)
    xs = np.array([a.read((0.0, 0.0, 0.0)) for _ in range(5000)])
    ys = np.array([b.read((0.0, 0.0, 0.0)) for _ in range(5000)])
    assert np.array_equal(xs, ys)  # same seed, same noise
    assert xs.std() == pytest.approx(0.2, rel=0.05)
    assert abs(xs.mean()) < 0.01


def test_sensor_seed_changes_the_noise_but_not_the_flight(vanguard):
    other = dataclasses.replace(vanguard,
                                sensors=dataclasses.replace(vanguard.sensors, seed=2))
    a, b = Plant(vanguard), Plant(other)
    a.advance((0.0,), 2000)
    b.advance((0.0,), 2000)
    assert a.truth() == b.truth()
    assert a.imu_sample().gyro != b.imu_sample().gyro


def test_delay_returns_the_reading_of_n_periods_ago():
    g = _gyro(delay_s=0.03)
    out = [g.read((float(k), 0.0, 0.0))[0] for k in range(10)]
    assert out[3:] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def test_flight_software_converts_the_gyro_in_one_place(vanguard):
    cfg = make_config(vanguard)
    deg = ImuSample(seq=0, t_ns=0, gyro=(57.29577951308232, 0.0, 0.0), accel=(0.0, 0.0, 0.0),
                    baro_alt_m=0.0)
    assert roll_rate_of(cfg, deg) == pytest.approx(1.0)
    flipped = dataclasses.replace(vanguard, controller=dataclasses.replace(
        vanguard.controller, gyro_unit="rad/s", gyro_roll_axis="-y"))
    s = ImuSample(seq=0, t_ns=0, gyro=(9.0, 0.25, 9.0), accel=(0.0, 0.0, 0.0), baro_alt_m=0.0)
    assert roll_rate_of(make_config(flipped), s) == -0.25


def test_default_vanguard_gyro_is_noisy_and_in_degrees(vanguard):
    assert isinstance(vanguard.sensors, Sensors)
    pl = Plant(vanguard)
    pl.advance((0.0,), 500)
    reads = []
    for _ in range(200):
        pl.advance((0.0,), 10)
        s, t = pl.imu_sample(), pl.truth()
        reads.append(s.gyro[0] - math.degrees(t.roll_rate_rad_s) * 1.005)
    err = np.array(reads)
    assert err.std() == pytest.approx(0.1, rel=0.3)
    assert err.mean() == pytest.approx(0.05, abs=0.03)


# --- servo ---------------------------------------------------------------------------------


def _servo_plant(vanguard, **servo):
    sc = dataclasses.replace(vanguard, servo=dataclasses.replace(vanguard.servo, **servo))
    return Plant(sc)


def test_servo_target_is_quantised_to_its_position_steps(vanguard):
    pl = _servo_plant(vanguard, time_constant_s=0.0, max_rate_deg_s=0.0, deadband_steps=0)
    step = 2 * math.pi / 4096
    pl.advance((0.0123,), 1)
    assert pl.fin_pos_rad == pytest.approx(round(0.0123 / step) * step, abs=1e-15)
    assert pl.truth().fin_cmd_rad == 0.0123


def test_servo_speed_is_limited(vanguard):
    pl = _servo_plant(vanguard, time_constant_s=0.0)
    pl.advance((math.radians(10),), 10)  # 10 ms at 270 deg/s: 2.7 deg
    assert math.degrees(pl.fin_pos_rad) == pytest.approx(2.7, abs=0.01)


def test_servo_lags_like_a_first_order_system(vanguard):
    pl = _servo_plant(vanguard, max_rate_deg_s=0.0, deadband_steps=0, time_constant_s=0.02)
    target = 2 * math.pi / 4096 * 100
    pl.advance((target,), 20)  # one time constant
    assert pl.fin_pos_rad / target == pytest.approx(1 - math.exp(-1), abs=0.01)


def test_servo_does_not_move_inside_its_dead_band(vanguard):
    pl = _servo_plant(vanguard, deadband_steps=3, time_constant_s=0.0, max_rate_deg_s=0.0)
    step = 2 * math.pi / 4096
    pl.advance((2 * step,), 50)
    assert pl.fin_pos_rad == 0.0
    pl.advance((5 * step,), 1)
    assert pl.fin_pos_rad == pytest.approx(5 * step)


def test_the_pitot_probe_reads_impact_pressure():
    from plant_server.sensors import impact_pressure

    assert impact_pressure(1000.0, 0.0) == 1000.0
    assert impact_pressure(1000.0, 0.01) == pytest.approx(1000.0 * (1 + 0.01**2 / 4), rel=1e-6)
    # Mach 0.6: q_c / qbar = ((1 + 0.2 M^2)^3.5 - 1) / (0.7 M^2) = 1.0932
    assert impact_pressure(1000.0, 0.6) / 1000.0 == pytest.approx(1.0932, abs=1e-4)


def test_a_flight_s_samples_carry_the_pitot_reading():
    from bridge.wire import scenario as scn
    from plant_server.vehicles._rocket_plant import RocketPlant as Plant

    plant = Plant(scn.load("vanguard"))
    plant.advance((0.0,), 3000)  # 3 s: near burnout, Mach about 0.55
    truth, sample = plant.truth(), plant.imu_sample()
    assert 1.05 < sample.diff_pressure_pa / truth.qbar_pa < 1.10
