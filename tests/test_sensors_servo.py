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


def test_every_axis_is_scaled_and_quantised_alike():
    assert _gyro(unit="deg/s").read((1.0, 2.0, -3.0)) == pytest.approx(
        (math.degrees(1.0), math.degrees(2.0), math.degrees(-3.0)), rel=1e-15)
    assert _gyro(resolution=0.1).read((0.26, -0.26, 0.26)) == pytest.approx((0.3, -0.3, 0.3))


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


# --- the sensor models one part at a time ----------------------------------------------------


def _normals(seed: int, n: int) -> list[float]:
    return np.random.default_rng(seed).standard_normal(n).tolist()


def test_noise_is_the_generators_stream_in_blocks():
    from plant_server.sensors import Noise

    ref = _normals(3, 2 * Noise.BLOCK)
    n = Noise(np.random.default_rng(3))
    assert [n.take() for _ in range(Noise.BLOCK + 5)] == ref[:Noise.BLOCK + 5]
    n = Noise(np.random.default_rng(3))
    triples = [n.take3() for _ in range(Noise.BLOCK // 3 + 1)]
    assert [v for t in triples for v in t] == ref[:Noise.BLOCK + 3]
    # a triple never straddles two blocks: what is left of one is skipped
    n = Noise(np.random.default_rng(3))
    n.take()
    for _ in range(Noise.BLOCK // 3 - 1):
        n.take3()
    assert n.i == Noise.BLOCK - 2
    assert n.take3() == tuple(ref[Noise.BLOCK:Noise.BLOCK + 3])
    n = Noise(np.random.default_rng(3))
    n.take(), n.take(), n.take()
    assert n.take3() == tuple(ref[3:6])  # exactly three left in the block: no new block


def test_a_noisy_gyro_adds_its_bias_and_sigma_times_the_draws():
    g = _gyro(noise_std=0.3, bias=0.01)
    ref = _normals(7, 3)
    r = g.read((1.0, 2.0, 3.0))
    assert r == pytest.approx(tuple(v + 0.01 + 0.3 * n for v, n in
                                    zip((1.0, 2.0, 3.0), ref, strict=True)), rel=1e-15)


def test_a_noise_burst_adds_in_quadrature_and_reaches_an_ideal_gyro():
    ref = _normals(7, 6)
    g = _gyro(noise_std=0.3)
    r = g.read((0.0, 0.0, 0.0), noise_std=0.4)
    assert r == pytest.approx(tuple(0.5 * n for n in ref[:3]), rel=1e-12)
    ideal = _gyro()
    assert ideal.ideal
    r = ideal.read((1.0, 0.0, 0.0), noise_std=0.4)
    assert r == pytest.approx((1.0 + 0.4 * ref[0], 0.4 * ref[1], 0.4 * ref[2]), rel=1e-12)
    assert ideal.read((1.0, 0.0, 0.0)) == (1.0, 0.0, 0.0)  # the burst over: ideal again


def test_a_biased_gyro_without_noise_draws_nothing():
    g = _gyro(bias=0.25)
    assert not g.ideal
    assert g.read((1.0, -1.0, 0.0)) == (1.25, -0.75, 0.25)
    assert g.noise.buf == []


@pytest.mark.parametrize("kw", [{"noise_std": 0.1}, {"bias": 0.1}, {"resolution": 0.1},
                                {"range": 1.0}])
def test_any_imperfection_makes_a_gyro_not_ideal(kw):
    assert not _gyro(**kw).ideal
    assert _gyro(scale_error=0.1, delay_s=0.01).ideal  # these act on the ideal path too


def test_the_range_clips_every_axis_at_once():
    g = _gyro(range=1.0)
    assert g.read((0.5, -3.0, 1.0)) == (0.5, -1.0, 1.0)
    assert g.read((2.0, 0.25, -0.5)) == (1.0, 0.25, -0.5)
    assert g.read((-1.0, 1.0, 0.0)) == (-1.0, 1.0, 0.0)


def test_an_extra_delay_reaches_back_at_most_the_history_kept():
    g = _gyro(delay_s=0.02)  # 2 periods of 0.01 s; a second more is kept
    assert g.history.maxlen == 2 + 100 + 1
    out = [g.read((float(k), 0.0, 0.0), extra_delay=1)[0] for k in range(6)]
    assert out == [0.0, 0.0, 0.0, 0.0, 1.0, 2.0]
    for k in range(6, 200):
        g.read((float(k), 0.0, 0.0))
    assert g.read((200.0, 0.0, 0.0), extra_delay=1000)[0] == 200.0 - 102


def test_the_barometer_adds_bias_noise_resolution_and_delay():
    from plant_server.sensors import Baro
    from plant_server.vehicles.rocket import Barometer

    ref = _normals(5, 3)
    b = Baro(Barometer(noise_std_m=0.5, bias_m=2.0), np.random.default_rng(5), 0.01)
    assert [b.read(100.0) for _ in range(3)] == pytest.approx(
        [102.0 + 0.5 * n for n in ref], rel=1e-15)
    b = Baro(Barometer(resolution_m=0.5), np.random.default_rng(5), 0.01)
    assert (b.read(100.26), b.read(100.24), b.read(-0.3)) == (100.5, 100.0, -0.5)
    b = Baro(Barometer(delay_s=0.02), np.random.default_rng(5), 0.01)
    assert [b.read(float(k)) for k in range(5)] == [0.0, 0.0, 0.0, 1.0, 2.0]
    assert b.noise.buf == []


def test_the_pitot_adds_bias_noise_and_resolution():
    from plant_server.sensors import PitotProbe, impact_pressure
    from plant_server.vehicles.rocket import Pitot

    ref = _normals(4, 2)
    p = PitotProbe(Pitot(noise_std_pa=3.0, bias_pa=10.0), np.random.default_rng(4))
    q = impact_pressure(1000.0, 0.5)
    assert [p.read(1000.0, 0.5) for _ in range(2)] == pytest.approx(
        [q + 10.0 + 3.0 * n for n in ref], rel=1e-15)
    p = PitotProbe(Pitot(resolution_pa=25.0), np.random.default_rng(4))
    assert p.read(1000.0, 0.0) == 1000.0 and p.read(1013.0, 0.0) == 1025.0
    assert p.noise.buf == []


def test_impact_pressure_is_continuous_where_the_formula_changes():
    from plant_server.sensors import impact_pressure

    below, at = impact_pressure(1000.0, 0.000999), impact_pressure(1000.0, 0.001)
    assert below == pytest.approx(1000.0 * (1 + 0.000999**2 / 4), rel=1e-15)
    assert at == pytest.approx(below, rel=1e-8)
    # the next term of the series: qbar (1 + M^2/4 + M^4/40)
    assert impact_pressure(1000.0, 0.3) == pytest.approx(1000.0 * (1 + 0.09 / 4 + 0.0081 / 40),
                                                         rel=1e-5)


def _schedule(*specs):
    from bridge.wire.scenario import parse_fault
    from plant_server.faults import FaultSchedule

    s = FaultSchedule(tuple(parse_fault(x) for x in specs))
    s.update(0)
    return s


def _channel(**kw):
    from plant_server.sensors import Channel, ChannelConfig

    return Channel("theta_rad", ChannelConfig(**kw), np.random.default_rng(9), 0.01)


def test_a_channel_adds_bias_noise_resolution_and_delay():
    ref = _normals(9, 3)
    c = _channel(noise_std=0.1, bias=1.0)
    assert [c.read(2.0) for _ in range(3)] == pytest.approx([3.0 + 0.1 * n for n in ref],
                                                             rel=1e-15)
    c = _channel(resolution=0.25)
    assert (c.read(0.3), c.read(0.4), c.read(-0.1)) == (0.25, 0.5, -0.0)
    c = _channel(delay_s=0.03)
    assert c.delay == 3 and c.history.maxlen == 3 + 100 + 1
    assert [c.read(float(k)) for k in range(6)] == [0.0, 0.0, 0.0, 0.0, 1.0, 2.0]
    assert c.noise.buf == []


def test_a_channels_faults():
    ref = _normals(9, 2)
    c = _channel(noise_std=0.3)
    assert c.read(1.0, _schedule("theta_rad:noise@0=0.4")) == pytest.approx(
        1.0 + 0.5 * ref[0], rel=1e-12)
    assert c.read(1.0, _schedule("omega_rad_s:noise@0=0.4")) == pytest.approx(
        1.0 + 0.3 * ref[1], rel=1e-12)  # another channel's fault
    c = _channel()
    delay = _schedule("theta_rad:delay@0=0.02")
    assert [c.read(float(k), delay) for k in range(5)] == [0.0, 0.0, 0.0, 1.0, 2.0]
    assert c.read(5.0, _schedule()) == 5.0  # no fault active: no delay
    stuck = _schedule("theta_rad:stuck@0")
    assert c.read(6.0, stuck) == 5.0 and c.read(7.0, stuck) == 5.0
    assert _channel().read(4.0, stuck) == 4.0  # stuck before any reading: the reading
    assert c.read(8.0, _schedule("theta_rad:off@0")) == 0.0
    assert math.isnan(c.read(8.0, _schedule("theta_rad:nan@0")))
    assert c.read(9.0, _schedule("omega_rad_s:nan@0")) == 9.0
    assert c.last == 9.0
    # a delay fault adds to the channel's own delay
    slow = _channel(delay_s=0.01)
    delay = _schedule("theta_rad:delay@0=0.02")
    assert [slow.read(float(k), delay) for k in range(6)] == [0.0, 0.0, 0.0, 0.0, 1.0, 2.0]


def test_streams_are_independent_and_reproducible():
    from plant_server.sensors import streams

    a, b = streams(1, 3), streams(1, 4)
    assert len(a) == 3 and len(b) == 4
    draws = [g.standard_normal(4).tolist() for g in a]
    assert draws == [g.standard_normal(4).tolist() for g in b[:3]]
    assert draws[0] != draws[1] != draws[2]
    assert streams(2, 1)[0].standard_normal(4).tolist() != draws[0]
