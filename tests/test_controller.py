"""Unit tests of the roll-rate PID (flightsw/laws/pid.py) and the control cycle
(flightsw/core.py) with the roll law and its presets (flightsw/laws/roll.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import signal

from bridge.wire import scenario as scn
from bridge.wire.contract import float32
from flightsw import core
from flightsw.laws import roll as presets
from flightsw.laws.pid import (
    ANTI_WINDUP_MODES,
    PidGains,
    PidLimits,
    PidState,
    pid_step,
    retune,
    saturate,
)
from flightsw.laws.roll import ControlInfo
from plant_server.vehicles.rocket import ImuSample

DT = 0.01


@pytest.fixture(scope="module")
def vanguard():
    """The Vanguard scenario, its flight software told the gyro reports rad/s, so the samples
    below can be written in rad/s."""
    sc = scn.load("vanguard")
    return dataclasses.replace(sc, controller=dataclasses.replace(sc.controller,
                                                                  gyro_unit="rad/s"))


def run(gains, limits, errors, dt=DT, state=None):
    """pid_step over an error sequence (reference 0, measurement -e, so error = e)."""
    state = state or PidState()
    infos = []
    for e in errors:
        state, info = pid_step(gains, limits, state, 0.0, -e, dt)
        infos.append(info)
    return state, infos


def sample(t_ns: int, p: float, seq: int = 0) -> ImuSample:
    return ImuSample(seq=seq, t_ns=t_ns, gyro=(p, 0.0, 0.0), accel=(0.0, 0.0, 0.0),
                     baro_alt_m=0.0)


# --- saturation --------------------------------------------------------------------------------


def test_saturate():
    assert saturate(2.0, 1.0) == 1.0
    assert saturate(-2.0, 1.0) == -1.0
    assert saturate(0.25, 1.0) == 0.25
    assert saturate(1.0, 1.0) == 1.0
    assert saturate(-1.0, 1.0) == -1.0


@pytest.mark.parametrize("mode", ANTI_WINDUP_MODES)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_output_is_limited_to_deflection(mode, sign):
    gains = PidGains(kp=50.0, ki=5.0, kd=0.5, tf=0.02)
    limits = PidLimits(output_limit=0.2, anti_windup=mode)
    _, infos = run(gains, limits, [sign * 1.0] * 50)
    for info in infos:
        assert abs(info.output) <= 0.2
        assert info.output == sign * 0.2
        assert info.saturated
        assert abs(info.output_raw) > 0.2
        assert info.valid


def test_output_inside_the_limit_is_not_saturated():
    gains = PidGains(kp=2.0)
    _, (info,) = run(gains, PidLimits(output_limit=1.0), [0.1])
    assert info.output == info.output_raw == pytest.approx(0.2, rel=1e-15)
    assert not info.saturated


def test_proportional_term_is_kp_times_error():
    gains = PidGains(kp=2.89)
    state, info = pid_step(gains, PidLimits(10.0), PidState(), 0.5, 0.25, DT)
    assert info.error == 0.25
    assert info.p == 2.89 * 0.25
    assert info.i == 0.0 and info.d == 0.0
    assert info.output == info.p
    assert state.prev_error == 0.25
    assert state.output == info.output
    assert state.started


# --- anti-windup -------------------------------------------------------------------------------


def test_conditional_anti_windup_stops_integrator_growing_while_saturated():
    gains = PidGains(kp=10.0, ki=2.0)
    limits = PidLimits(output_limit=0.5, anti_windup="conditional")
    state, infos = run(gains, limits, [1.0] * 500)
    assert all(info.saturated for info in infos)
    assert state.integrator == 0.0  # P alone saturates, so I may not grow at all
    state, infos = run(gains, limits, [-1.0] * 500)
    assert state.integrator == 0.0


def test_conditional_anti_windup_integrates_when_not_saturated():
    gains = PidGains(kp=0.1, ki=2.0)
    limits = PidLimits(output_limit=0.5, anti_windup="conditional")
    state, infos = run(gains, limits, [0.1] * 10)
    assert not any(info.saturated for info in infos)
    assert state.integrator == pytest.approx(10 * 2.0 * 0.1 * DT, rel=1e-12)


def test_conditional_anti_windup_stops_short_of_the_limit_and_recovers_at_once():
    gains = PidGains(kp=0.1, ki=3.0)
    limits = PidLimits(output_limit=0.5, anti_windup="conditional")
    step = 3.0 * 1.0 * DT
    state, infos = run(gains, limits, [1.0] * 1000)  # 10 s at e = 1
    # the integrator grew while the output stayed inside the limit, then stopped
    assert 0.5 - step < state.integrator + 0.1 <= 0.5
    assert all(info.output <= 0.5 for info in infos)
    assert infos[-1].i == infos[-2].i == state.integrator
    # the error reverses: the output comes off the limit on the first step
    _, (info,) = run(gains, limits, [-1.0], state=state)
    assert info.output == pytest.approx(state.integrator - step - 0.1, rel=1e-12)


def test_conditional_anti_windup_lets_the_integrator_grow_onto_the_limit_exactly():
    """An output that reaches the limit and does not pass it is not saturated: the
    integrator takes its step."""
    gains = PidGains(kp=0.0, ki=1.0)
    limits = PidLimits(output_limit=1.0, anti_windup="conditional")
    for sign in (1.0, -1.0):
        state = PidState(integrator=0.5 * sign, started=True)
        new, info = pid_step(gains, limits, state, 0.5 * sign, 0.0, 1.0)
        assert new.integrator == info.output == sign and not info.saturated


def test_conditional_anti_windup_lets_integrator_unwind_while_saturated():
    # a large filtered derivative holds the output at the upper limit while the error is
    # negative: the integrator moves back towards zero, which it may
    gains = PidGains(kp=0.0, ki=1.0, kd=0.0, tf=1.0)
    limits = PidLimits(output_limit=0.5, anti_windup="conditional")
    state = PidState(integrator=0.3, derivative=10.0, prev_error=-0.2, started=True)
    new, info = pid_step(gains, limits, state, 0.0, 0.2, DT)
    assert info.saturated and info.output == 0.5
    assert new.integrator == pytest.approx(0.3 - 0.2 * DT, rel=1e-12)


def test_without_anti_windup_integrator_winds_up():
    gains = PidGains(kp=10.0, ki=2.0)
    limits = PidLimits(output_limit=0.5, anti_windup="none")
    state, infos = run(gains, limits, [1.0] * 500)
    assert all(info.saturated for info in infos)
    assert state.integrator == pytest.approx(500 * 2.0 * 1.0 * DT, rel=1e-9)  # = 10
    assert state.integrator > 10 * limits.output_limit
    # wound up: a reversed error leaves the output saturated high for a long time
    state, infos = run(gains, limits, [-0.01] * 100, state=state)
    assert all(info.output == 0.5 for info in infos)


def test_clamp_mode_bounds_integral_term():
    gains = PidGains(kp=10.0, ki=2.0)
    limits = PidLimits(output_limit=0.5, anti_windup="clamp")
    state, infos = run(gains, limits, [1.0] * 500)
    assert all(abs(info.i) <= 0.5 for info in infos)
    assert state.integrator == 0.5  # unlike conditional, it grows to the limit
    state, infos = run(gains, limits, [-1.0] * 1000, state=state)
    assert state.integrator == -0.5
    assert min(info.i for info in infos) == -0.5


@pytest.mark.parametrize("mode", ANTI_WINDUP_MODES)
def test_anti_windup_modes_agree_while_unsaturated(mode):
    gains = PidGains(kp=0.5, ki=0.7, kd=0.05, tf=0.1)
    errors = [0.1 * math.sin(0.05 * k) for k in range(300)]
    _, ref = run(gains, PidLimits(100.0, "none"), errors)
    _, got = run(gains, PidLimits(100.0, mode), errors)
    assert [i.output for i in got] == [i.output for i in ref]


# --- invalid input -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("reference", "measurement", "dt"),
    [
        (0.0, math.nan, DT),
        (0.0, math.inf, DT),
        (0.0, -math.inf, DT),
        (math.nan, 0.1, DT),
        (math.inf, 0.1, DT),
        (0.0, 0.1, math.nan),
        (0.0, 0.1, math.inf),
        (0.0, 0.1, 0.0),
        (0.0, 0.1, -DT),
    ],
)
def test_nonfinite_measurement_leaves_state_unchanged_and_output_zero(reference, measurement,
                                                                      dt):
    gains = PidGains(kp=2.0, ki=1.0, kd=0.3, tf=0.05)
    limits = PidLimits(output_limit=0.5)
    state, _ = run(gains, limits, [0.0, 0.1, 0.2, 0.15])
    new, info = pid_step(gains, limits, state, reference, measurement, dt)
    assert new == state
    assert info.output == 0.0
    assert info.output_raw == 0.0
    assert info.p == info.i == info.d == 0.0
    assert not info.valid
    assert not info.saturated
    # and the next good sample carries on from where the state was
    after_bad, good = pid_step(gains, limits, new, 0.0, -0.1, DT)
    after_none, expected = pid_step(gains, limits, state, 0.0, -0.1, DT)
    assert after_bad == after_none and good == expected


def test_invalid_first_step_keeps_controller_unstarted():
    gains = PidGains(kp=1.0, kd=1.0)
    state, info = pid_step(gains, PidLimits(10.0), PidState(), 0.0, math.nan, DT)
    assert state == PidState()
    assert not state.started
    state, info = pid_step(gains, PidLimits(10.0), state, 0.0, -1.0, DT)
    assert info.d == 0.0  # still the first valid step: no kick


def test_integrator_overflow_keeps_previous_integrator():
    gains = PidGains(kp=0.0, ki=1e308)
    limits = PidLimits(output_limit=1.0, anti_windup="none")
    state = PidState(integrator=0.25, started=True)
    new, info = pid_step(gains, limits, state, 0.0, -1e10, 1.0)
    assert new.integrator == 0.25
    assert math.isfinite(info.output)


# --- derivative --------------------------------------------------------------------------------


def test_first_step_has_no_derivative_kick():
    gains = PidGains(kp=0.0, kd=1.0)
    limits = PidLimits(output_limit=1e6)
    _, infos = run(gains, limits, [1.0, 1.0, 3.0])
    assert infos[0].d == 0.0
    assert infos[0].output == 0.0
    assert infos[1].d == 0.0  # no change in error
    assert infos[2].d == pytest.approx(1.0 * (3.0 - 1.0) / DT, rel=1e-12)


def test_filtered_derivative_follows_backward_euler_recursion():
    kd, tf = 0.3, 0.05
    gains = PidGains(kp=0.0, kd=kd, tf=tf)
    errors = [0.0, 0.5, 0.7, 0.2, -0.1, -0.1, 0.0]
    _, infos = run(gains, PidLimits(1e6), errors)
    d_prev, e_prev = 0.0, 0.0
    for e, info in zip(errors, infos, strict=True):
        d = (tf * d_prev + kd * (e - e_prev)) / (tf + DT)
        assert info.d == pytest.approx(d, rel=1e-12, abs=1e-15)
        d_prev, e_prev = d, e


def pid_transfer_function(kp, ki, kd, tf):
    """Kp + Ki/s + Kd s/(Tf s + 1) over the common denominator s (Tf s + 1)."""
    num = [kp * tf + kd, kp + ki * tf, ki]
    den = [tf, 1.0, 0.0]
    return num, den


@pytest.mark.parametrize("method", ["backward_diff", "gbt"])
@pytest.mark.parametrize(
    ("kp", "ki", "kd", "tf", "dt"),
    [
        (2.0, 1.5, 0.3, 0.05, 0.01),
        (0.499, 0.6707, 0.338, 0.778, 0.01),  # pid-ksp
        (1.0, 0.0, 0.2, 0.1, 0.002),
        (0.5, 3.0, 0.0, 0.01, 0.02),
    ],
)
def test_discretisation_matches_backward_euler_of_continuous_pid(method, kp, ki, kd, tf, dt):
    num, den = pid_transfer_function(kp, ki, kd, tf)
    kw = {"alpha": 1.0} if method == "gbt" else {}
    numd, dend, _ = signal.cont2discrete((num, den), dt, method=method, **kw)
    rng = np.random.default_rng(42)
    e = rng.normal(scale=0.3, size=400)
    e[0] = 0.0  # the controller skips the derivative on its first step
    _, y = signal.dlsim((np.ravel(numd), dend, dt), e)
    _, infos = run(PidGains(kp, ki, kd, tf), PidLimits(1e9, "none"), e, dt=dt)
    u = np.array([info.output for info in infos])
    assert not any(info.saturated for info in infos)
    np.testing.assert_allclose(u, np.ravel(y), rtol=0, atol=1e-9)


def test_discretisation_differs_from_transfer_function_only_by_the_skipped_kick():
    kp, ki, kd, tf, dt = 2.0, 1.5, 0.3, 0.05, 0.01
    num, den = pid_transfer_function(kp, ki, kd, tf)
    numd, dend, _ = signal.cont2discrete((num, den), dt, method="backward_diff")
    e = np.random.default_rng(3).normal(size=200)
    e[0] = 0.8
    _, y = signal.dlsim((np.ravel(numd), dend, dt), e)
    _, infos = run(PidGains(kp, ki, kd, tf), PidLimits(1e9, "none"), e, dt=dt)
    u = np.array([info.output for info in infos])
    k = np.arange(len(e))
    kick = kd * e[0] / (tf + dt) * (tf / (tf + dt)) ** k  # the filter's response to e[0]
    np.testing.assert_allclose(u + kick, np.ravel(y), rtol=0, atol=1e-9)
    assert abs(u[0] - y[0, 0]) > 1.0  # so the kick is really there in the transfer function


def test_pi_matches_scipy_with_any_first_error():
    kp, ki, dt = 2.89, 1.877, 0.01
    numd, dend, _ = signal.cont2discrete(([kp, ki], [1.0, 0.0]), dt, method="backward_diff")
    e = np.random.default_rng(5).normal(size=300)
    _, y = signal.dlsim((np.ravel(numd), dend, dt), e)
    _, infos = run(PidGains(kp, ki), PidLimits(1e9, "none"), e, dt=dt)
    np.testing.assert_allclose([i.output for i in infos], np.ravel(y), rtol=0, atol=1e-9)


# --- the control cycle -------------------------------------------------------------------------


def test_make_config_from_scenario(vanguard):
    cfg = core.make_config(vanguard)
    assert cfg.controller == "pi-vanguard-scheduled"
    assert cfg.schedule == presets.PRESETS["pi-vanguard-scheduled"].schedule
    cfg = core.make_config(vanguard, "pi-vanguard")
    assert cfg.gains == presets.PRESETS["pi-vanguard"].gains and cfg.schedule is None
    assert cfg.limits.output_limit == pytest.approx(math.radians(10.0), rel=1e-15)
    assert cfg.limits.anti_windup == "conditional"
    assert cfg.sign == -1
    assert cfg.control_period_ns == 10_000_000
    assert cfg.nominal_dt_s == pytest.approx(0.01, rel=1e-15)
    # the default law's own name, with no [controllers] table of that name: the default
    assert core.make_config(vanguard, "roll") == core.make_config(vanguard)


def test_make_config_uses_the_smaller_deflection_and_controller_units(vanguard):
    sc = dataclasses.replace(vanguard, fins=dataclasses.replace(vanguard.fins,
                                                                max_deflection_deg=5.0))
    cfg = core.make_config(sc, controller="pi-ksp", anti_windup="clamp")
    # KSP gains command a fraction of 10 deg: 5 deg is half a unit
    assert cfg.limits.output_limit == pytest.approx(0.5, rel=1e-12)
    assert cfg.output_scale_rad == presets.KSP_UNIT_RAD
    assert cfg.limits.anti_windup == "clamp"


def test_sign_correction_flips_fin_command(vanguard):
    cfg = core.make_config(vanguard)
    assert cfg.sign == -1
    flipped = core.make_config(dataclasses.replace(
        vanguard, controller=dataclasses.replace(vanguard.controller, sign=1)))
    s = sample(0, 0.05)  # rolling at +0.05 rad/s: error -0.05, controller output negative
    _, (fin, *_), info, _ = core.control_step(cfg, core.initial_state(cfg), s)
    _, (fin_flipped, *_), info_flipped, _ = core.control_step(flipped, core.initial_state(cfg), s)
    assert fin_flipped < 0.0
    assert fin > 0.0  # sign -1 turns it into a positive deflection
    assert fin == -fin_flipped
    assert info.output_rad == fin and info_flipped.output_rad == fin_flipped
    assert info.p == info_flipped.p  # the controller itself is unchanged
    expected = float32(-1 * cfg.gains.kp * -0.05 + -1 * cfg.gains.ki * -0.05 * 0.01)
    assert fin == expected


def test_fin_command_is_limited_to_the_scenario_deflection(vanguard):
    cfg = core.make_config(vanguard)
    state = core.initial_state(cfg)
    limit = float32(math.radians(10.0))
    for k, p in enumerate([10.0, 10.0, -10.0, -10.0]):
        state, (fin, *_), info, _ = core.control_step(cfg, state, sample(k * 10_000_000, p, seq=k))
        assert abs(fin) == limit
        assert info.saturated
        assert fin == math.copysign(limit, p)  # error = -p, and sign -1 flips the output


def test_dt_from_timestamps_is_clamped_to_band(vanguard):
    cfg = core.make_config(vanguard, anti_windup="none")
    ki, e, nominal = cfg.gains.ki, 0.01, cfg.nominal_dt_s
    times = [0, 1, 12_000_001, 1_000_000_000, 1_000_000_000 + 3_000_000]
    expected_dt = [nominal, core.DT_BAND[0] * nominal, 0.012, core.DT_BAND[1] * nominal,
                   core.DT_BAND[0] * nominal]
    state = core.initial_state(cfg)
    prev_i = 0.0
    for k, (t, dt) in enumerate(zip(times, expected_dt, strict=True)):
        state, _, info, _ = core.control_step(cfg, state, sample(t, -e, seq=k))
        assert info.i - prev_i == pytest.approx(ki * e * dt, rel=1e-9)
        prev_i = info.i
        assert state.last_t_ns == t
    assert state.steps == len(times)


def test_fin_command_is_float32(vanguard):
    cfg = core.make_config(vanguard)
    state = core.initial_state(cfg)
    rounded = 0
    for k in range(50):
        p = 0.01 * math.sin(0.3 * k) + 0.0002 * k
        state, (fin, *_), info, _ = core.control_step(cfg, state, sample(k * 10_000_000, p, seq=k))
        assert type(fin) is float
        assert fin == float(np.float32(fin))
        assert info.output_rad == fin
        assert not info.saturated
        assert fin == float(np.float32(info.output_raw_rad))  # the float64 command, rounded
        rounded += fin != info.output_raw_rad
    assert rounded > 40  # the rounding really happens


def test_control_info_describes_the_step(vanguard):
    cfg = core.make_config(vanguard)
    state, _, _, _ = core.control_step(cfg, core.initial_state(cfg), sample(0, 0.01, seq=4))
    state, (fin, *_), info, _ = core.control_step(cfg, state, sample(10_000_000, 0.02, seq=5))
    assert isinstance(info, ControlInfo)
    assert info.seq == 1
    assert info.sample_seq == 5
    assert info.t_ns == 10_000_000
    assert info.reference_rad_s == 0.0
    assert info.measurement_rad_s == 0.02
    assert info.error_rad_s == -0.02
    assert info.output_raw_rad == pytest.approx(-(info.p + info.i + info.d), rel=1e-12)
    assert ControlInfo.decode(info.encode()) == info


def test_invalid_sample_puts_fins_neutral_then_resumes_without_a_kick(vanguard):
    cfg = core.make_config(vanguard)
    state, _, _, _ = core.control_step(cfg, core.initial_state(cfg), sample(0, 0.05))
    bad, (fin, *_), info, status = core.control_step(cfg, state,
                                                     sample(10_000_000, math.nan, seq=1))
    assert fin == 0.0
    assert info.output_rad == 0.0
    assert not info.saturated
    assert info.failsafe == "gyro not finite"
    assert status == "FAILSAFE gyro not finite: fins neutral"
    assert bad.pid == state.pid  # frozen
    assert bad.invalid_samples == 1
    assert bad.steps == 2
    # the next good sample resumes: dt restarts from the nominal period, not from the gap
    good, _, info, status = core.control_step(cfg._replace(gains=cfg.gains._replace(kp=0.0)),
                                              bad, sample(20_000_000, 0.05, seq=2))
    assert status.startswith("FAILSAFE cleared")
    assert info.failsafe == "" and good.failsafe == ""
    assert info.i - state.pid.integrator == pytest.approx(cfg.gains.ki * -0.05 * 0.01,
                                                          rel=1e-9)
    assert info.d == 0.0  # no derivative kick either
    assert good.invalid_samples == 1


def test_is_control_sample(vanguard):
    sc = scn.with_overrides(vanguard, imu_rate_hz=500)
    sc = dataclasses.replace(sc, timing=dataclasses.replace(sc.timing, control_rate_hz=100))
    cfg = core.make_config(sc)
    assert core.is_control_sample(cfg, sample(0, 0.0))
    assert not core.is_control_sample(cfg, sample(2_000_000, 0.0))
    assert core.is_control_sample(cfg, sample(10_000_000, 0.0))


def test_open_loop_preset_holds_fins_neutral(vanguard):
    cfg = core.make_config(vanguard, controller="open-loop")
    state = core.initial_state(cfg)
    for k in range(20):
        state, (fin, *_), _, _ = core.control_step(cfg, state, sample(k * 10_000_000, 1.0, seq=k))
        assert fin == 0.0


def test_open_loop_step_is_neutral_until_its_time(vanguard):
    cfg = core.make_config(vanguard, controller="open-loop", fin_deg=5.0, step_at_s=0.05)
    state, fins = core.initial_state(cfg), []
    for k in range(10):
        state, (fin, *_), _, _ = core.control_step(cfg, state, sample(k * 10_000_000, 1.0, seq=k))
        fins.append(fin)
    assert fins == [0.0] * 5 + [float32(math.radians(5.0))] * 5


@pytest.mark.parametrize(("fin_deg", "step_at_s"), [(None, 1.0), (5.0, -0.5),
                                                     (5.0, math.inf), (5.0, math.nan)])
def test_a_step_time_needs_a_fin_deflection_and_a_time(vanguard, fin_deg, step_at_s):
    with pytest.raises(ValueError, match="step time"):
        core.make_config(vanguard, "open-loop", fin_deg=fin_deg, step_at_s=step_at_s)


# --- presets -----------------------------------------------------------------------------------


def test_unknown_preset_names_known_ones(vanguard):
    with pytest.raises(presets.UnknownPreset) as info:
        presets.get("bang-bang")
    msg = str(info.value)
    assert "bang-bang" in msg
    for name in presets.PRESETS:
        assert name in msg
    assert issubclass(presets.UnknownPreset, ValueError)
    with pytest.raises(presets.UnknownPreset, match="pi-vanguard"):
        core.make_config(vanguard, controller="bang-bang")


def test_presets_have_thesis_gains():
    assert presets.get("pi-vanguard").gains == PidGains(kp=2.89, ki=1.877)
    assert presets.get("pi-vanguard").output_scale_rad == 1.0
    assert presets.get("pid-ksp").gains == PidGains(0.499, 0.6707, 0.338, 0.778)
    assert presets.get("p-ksp").output_scale_rad == pytest.approx(math.radians(10.0))
    for preset in presets.PRESETS.values():
        assert preset.output_scale_rad > 0
        assert preset.gains.tf >= 0


def test_retune_keeps_the_output_and_the_next_step_continuous():
    old, new = PidGains(2.89, 1.877, kd=0.1, tf=0.05), PidGains(1.2, 0.9, kd=0.3, tf=0.05)
    limits = PidLimits(0.5)
    state = PidState()
    for k in range(20):
        state, info = pid_step(old, limits, state, 0.0, 0.08 - 0.002 * k, 0.01)
    tuned = retune(old, new, limits, state)
    assert new.kp * tuned.prev_error + tuned.integrator + tuned.derivative == pytest.approx(
        info.output, abs=1e-12)
    # one more step at the same error moves the output by the integral and the decay of the
    # filtered derivative only, not by the change of Kp
    nxt, after = pid_step(new, limits, tuned, 0.0, 0.08 - 0.002 * 19, 0.01)
    expected = new.ki * tuned.prev_error * 0.01 + nxt.derivative - tuned.derivative
    assert after.output - info.output == pytest.approx(expected, abs=1e-12)
    _, kicked = pid_step(new, limits, state, 0.0, 0.08 - 0.002 * 19, 0.01)
    assert abs(kicked.output - info.output) > 0.05  # what retune prevents


def test_retune_leaves_a_fresh_state_and_equal_gains_alone():
    g, limits = PidGains(1.0, 1.0), PidLimits(1.0)
    assert retune(g, PidGains(2.0), limits, PidState()) == PidState()
    s, _ = pid_step(g, limits, PidState(), 0.0, 0.3, 0.01)
    assert retune(g, g, limits, s) is s


# --- the fin command's slew limit ---------------------------------------------------------------


def _with_slew(sc, deg_s: float):
    return dataclasses.replace(sc, controller=dataclasses.replace(
        sc.controller, output_rate_limit_deg_s=deg_s))


def test_the_slew_limit_moves_the_fin_command_at_most_rate_times_dt_per_step(vanguard):
    """A roll rate that makes the PI ask for the full deflection at once: limited to 50 deg/s
    the command walks there 0.5 deg a step, and comes back the same way."""
    cfg = core.make_config(_with_slew(vanguard, 50.0))
    free = core.make_config(vanguard)
    assert cfg.output_rate_rad_s == pytest.approx(math.radians(50.0))
    step = math.radians(50.0) * 0.01
    state, unlimited = core.initial_state(cfg), core.initial_state(free)
    fins, free_fins = [0.0], [0.0]
    for k in range(80):
        p = 1.0 if k < 30 else -1.0
        state, (fin, *_), info, _ = core.control_step(cfg, state,
                                                      sample(k * 10_000_000, p, seq=k))
        unlimited, (free_fin, *_), _, _ = core.control_step(free, unlimited,
                                                            sample(k * 10_000_000, p, seq=k))
        fins.append(fin)
        free_fins.append(free_fin)
        assert info.output_rad == fin and state.fin_rad == fin
    moves = np.abs(np.diff(fins))
    assert moves.max() <= step + 1e-6  # float32 on the wire
    assert moves[0] == pytest.approx(step, rel=1e-6)  # and it binds: the request was 10 deg
    assert np.abs(np.diff(free_fins)).max() > 10 * step
    limit = float32(math.radians(10.0))
    assert fins[30] == pytest.approx(limit, rel=1e-6)  # reached the stop after 20 steps
    assert fins[-1] == pytest.approx(-limit, rel=1e-6)  # and went all the way back, in 40


def test_a_flight_with_a_slew_limit_keeps_every_logged_command_within_it(tmp_path):
    """The Vanguard's PI limit-cycles between its fin stops at high dynamic pressure; with a
    100 deg/s slew limit in the scenario no two logged commands differ by more than 1 deg."""
    from bridge.tools.launcher import RunOptions, run

    from sitl_helpers import fin_commands, scenario_copy

    sc = scenario_copy(tmp_path, lambda t: t.replace(
        "[controller]\n", "[controller]\noutput_rate_limit_deg_s = 100.0\n"))
    run(RunOptions(in_process=True, plot=False, out=tmp_path / "run", scenario=str(sc),
                   controller="pi-vanguard", max_time=5.0))  # the thesis's banging gains
    fins = np.array([f for _, f in fin_commands(tmp_path / "run" / "flight.mcap")])
    step = math.radians(100.0) * 0.01
    moves = np.abs(np.diff(fins))
    assert len(fins) == 500 and moves.max() <= step + 1e-6
    assert np.sum(moves > 0.99 * step) > 50  # it is the limit that holds the command back
