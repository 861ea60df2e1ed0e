"""Unit tests of the single-loop PID law (``flightsw/laws/pid.py``, ``PidLaw``): the rules its
``[controller]`` section is checked against, the configuration it builds, its step, its
parameters as a ground station sees and sets them, and the info record of a step. The
``pid_step`` arithmetic itself is tested in ``tests/test_controller.py``."""

from __future__ import annotations

import dataclasses
import math
import re

import pytest

from bridge.wire import scenario as scn
from bridge.wire.scenario import ScenarioError
from flightsw.core import make_config
from flightsw.laws.pid import (
    LAW,
    PidControlInfo,
    PidGains,
    PidInfo,
    PidLimits,
    PidLoopState,
    PidState,
    pid_step,
    retune,
)
from plant_server.vehicles.booster import BoosterSample
from plant_server.vehicles.pendulum import PendulumSample


@pytest.fixture(scope="module")
def pendulum():
    return scn.load("pendulum")


@pytest.fixture(scope="module")
def booster():
    return scn.load("booster")


@pytest.fixture(scope="module")
def tpvtol():
    return scn.load("tpvtol")


def _section(sc, **fields):
    """The pendulum's ``[controllers.pid]`` (or the booster's) with some fields replaced."""
    return dataclasses.replace(sc.controllers["pid"], **fields)


# --- validate --------------------------------------------------------------------------------


def test_the_shipped_sections_pass(pendulum, booster):
    LAW.validate(pendulum, pendulum.controllers["pid"], "[controllers.pid]")
    LAW.validate(booster, booster.controllers["pid"], "[controllers.pid]")


@pytest.mark.parametrize(("fields", "message"), [
    ({"measure": "nope"}, "[x] measure: must be a field of the vehicle's sample "
                          "(theta_rad, omega_rad_s), got 'nope'"),
    ({"measure": "seq"}, "[x] measure: must be a field of the vehicle's sample "
                         "(theta_rad, omega_rad_s), got 'seq'"),
    ({"measure": "t_ns"}, "[x] measure: must be a field of the vehicle's sample "
                          "(theta_rad, omega_rad_s), got 't_ns'"),
    ({"kp": -1e-9}, "[x] kp: must not be negative"),
    ({"ki": -1.0}, "[x] ki: must not be negative"),
    ({"kd": -1.0}, "[x] kd: must not be negative"),
    ({"tf": -0.01}, "[x] tf: must not be negative"),
    ({"sign": 0}, "[x] sign: must be +1 or -1"),
    ({"sign": 2}, "[x] sign: must be +1 or -1"),
    ({"sign": -2}, "[x] sign: must be +1 or -1"),
    ({"output": 1}, "[x] output: must name one of the 1 actuators (0..0)"),
    ({"output": -1}, "[x] output: must name one of the 1 actuators (0..0)"),
    ({"stale_periods": 0}, "[x] stale_periods: must be at least 1"),
    ({"max_valid": -0.1}, "[x] max_valid: must not be negative"),
    ({"limit": -0.1}, "[x] limit: must not be negative"),
    ({"reference_over": "omega_rad_s"},
     "[x] reference_over: pendulum has no reference programme"),
    ({"reference_over": "nope"},
     "[x] reference_over: must be a field of the vehicle's sample, got 'nope'"),
])
def test_each_rule_names_its_field_and_why(pendulum, fields, message):
    with pytest.raises(ScenarioError, match=f"^{re.escape('pendulum.toml: ' + message)}$"):
        LAW.validate(pendulum, _section(pendulum, **fields), "[x]")


def test_the_edges_of_the_rules_are_accepted(pendulum):
    """Zero gains, limits and valid range (0: none), sign -1, output 0, one stale period."""
    LAW.validate(pendulum, _section(pendulum, kp=0.0, ki=0.0, kd=0.0, tf=0.0, sign=-1, output=0,
                                    stale_periods=1, max_valid=0.0, limit=0.0), "[x]")


def test_the_output_rule_counts_the_vehicles_actuators(tpvtol):
    section = dataclasses.replace(_section(scn.load("pendulum"), measure="gyro_rad_s"))
    LAW.validate(tpvtol, dataclasses.replace(section, output=2), "[x]")
    with pytest.raises(ScenarioError,
                       match=re.escape("[x] output: must name one of the 3 actuators (0..2)")):
        LAW.validate(tpvtol, dataclasses.replace(section, output=3), "[x]")


def test_a_reference_programme_needs_a_state_to_follow(booster):
    """``met_s`` is in the booster's sample but is no state of its programme."""
    section = _section(booster, measure="met_s")
    with pytest.raises(ScenarioError, match="^" + re.escape(
            "booster.toml: [x] measure: a reference programme gives booster's states "
            "(pitch_rad, pitch_rate_rad_s), got 'met_s'") + "$"):
        LAW.validate(booster, section, "[x]")
    LAW.validate(booster, dataclasses.replace(section, reference_over=""), "[x]")


def test_the_scenario_loader_applies_the_rules():
    with pytest.raises(ScenarioError, match=re.escape("[controllers.pid] kd: must not be")):
        scn.load("pendulum", sets=["controllers.pid.kd=-2.0"])


# --- configure, step, resume -----------------------------------------------------------------


def test_configure_builds_the_loop_from_the_section(pendulum):
    cfg = make_config(pendulum, "pid")
    c = pendulum.controllers["pid"]
    assert cfg.law is LAW
    assert cfg.measure == "theta_rad" and cfg.unit == "rad"
    assert cfg.gains == PidGains(c.kp, c.ki, c.kd, c.tf)
    assert cfg.limits == PidLimits(20.0, "conditional")  # the motor's torque limit
    assert (cfg.reference, cfg.sign, cfg.output, cfg.n_outputs) == (0.0, 1, 0, 1)
    assert cfg.control_period_ns == 10_000_000
    assert cfg.nominal_dt_s == pytest.approx(0.01, rel=1e-15)
    assert cfg.stale_periods == 3 and cfg.max_valid == (0.0,) and cfg.output_rate == 0.0
    assert cfg.ref_points == () and cfg.reference_over == ""
    assert LAW.initial_state(cfg) == PidLoopState(outputs=(0.0,))
    assert LAW.sensor_names(cfg) == (("theta_rad", "rad"),)
    assert LAW.measure(cfg, PendulumSample(seq=0, t_ns=0, theta_rad=0.25,
                                           omega_rad_s=-1.0)) == (0.25,)


def test_configure_takes_the_sections_limit_and_options(pendulum):
    section = _section(pendulum, limit=3.5, max_valid=0.7, output_rate_limit=40.0,
                       stale_periods=5, reference=0.1, sign=-1)
    cfg = LAW.configure(pendulum, section=section, anti_windup="clamp")
    assert cfg.limits == PidLimits(3.5, "clamp")
    assert (cfg.max_valid, cfg.output_rate, cfg.stale_periods) == ((0.7,), 40.0, 5)
    assert (cfg.reference, cfg.sign) == (0.1, -1)
    assert LAW.configure(pendulum, section=section, anti_windup="none").limits.anti_windup \
        == "none"


@pytest.mark.parametrize(("options", "message"), [
    ({"preset": "fast"}, "the pid law has no presets (got --controller fast)"),
    ({"fin_deg": 2.0, "step_at_s": 1.0}, "the pid law takes no fin_deg, step_at_s"),
    ({"anti_windup": "back-calculation"},
     "anti-windup must be one of ('none', 'clamp', 'conditional')"),
])
def test_configure_refuses_what_it_does_not_take(pendulum, options, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        LAW.configure(pendulum, section=pendulum.controllers["pid"], **options)


def test_configure_uses_the_scenarios_controller_without_a_section(pendulum):
    sc = dataclasses.replace(pendulum, controller=pendulum.controllers["pid"])
    assert LAW.configure(sc) == make_config(pendulum, "pid")


def test_the_step_drives_its_one_output_with_its_sign(tpvtol):
    section = dataclasses.replace(_section(scn.load("pendulum"), measure="gyro_rad_s"),
                                  kp=2.0, ki=0.0, kd=0.0, tf=0.0, output=1, sign=-1,
                                  reference=0.5, limit=100.0)
    cfg = LAW.configure(tpvtol, section=section)
    assert cfg.n_outputs == 3 and cfg.limits.output_limit == 100.0
    state = LAW.initial_state(cfg)
    new, out, (info, ref) = LAW.step(cfg, state, None, (0.25,), 0.01)
    assert out == (0.0, -0.5, 0.0)  # -1 * 2 * (0.5 - 0.25) on the second actuator
    assert ref == 0.5 and new.reference == 0.5
    assert info == PidInfo(0.25, 0.5, 0.0, 0.0, 0.5, 0.5, False, True)
    assert new.pid == PidState(0.0, 0.0, 0.25, 0.5, True)
    assert new._replace(pid=state.pid, reference=state.reference) == state


def test_the_limit_falls_back_to_the_actuators_own(tpvtol):
    section = dataclasses.replace(_section(scn.load("pendulum"), measure="gyro_rad_s"),
                                  output=2, limit=0.0)
    assert LAW.configure(tpvtol, section=section).limits.output_limit == 1.5696


def test_the_step_follows_the_reference_programme(booster):
    sc = scn.load("booster", sets=["reference.programme_met_s=[0.0, 10.0, 60.0]",
                                   "reference.programme_pitch_deg=[90.0, 90.0, 40.0]"])
    cfg = make_config(sc, "pid")
    assert cfg.reference_over == "met_s"
    assert cfg.ref_points == tuple((float(t), (math.radians(p),)) for t, p in
                                   ((0, 90), (0, 90), (10, 90), (10, 90), (60, 40), (60, 40)))
    sample = BoosterSample(seq=0, t_ns=0, pitch_rad=1.0, pitch_rate_rad_s=0.0, met_s=35.0,
                           stage=1.0)
    state = LAW.initial_state(cfg)
    new, out, (info, ref) = LAW.step(cfg, state, sample, (1.0,), 0.01)
    assert ref == pytest.approx(math.radians(65.0), rel=1e-12)
    assert new.reference == ref
    assert info.error == pytest.approx(ref - 1.0, rel=1e-12)
    assert out == (cfg.sign * info.output,)
    # without a programme the section's fixed reference holds, whatever the clock says
    fixed = make_config(booster, "pid")
    assert fixed.ref_points == ()
    _, _, (_, ref) = LAW.step(fixed, state, sample, (1.0,), 0.01)
    assert ref == booster.controllers["pid"].reference


def test_resume_restarts_the_derivative_and_keeps_the_rest(pendulum):
    cfg = make_config(pendulum, "pid")
    pid = PidState(0.3, 0.2, 0.1, 0.5, True)
    state = PidLoopState(pid=pid, reference=0.1, steps=7, outputs=(0.5,))
    resumed = LAW.resume(cfg, state)
    assert resumed == state._replace(pid=pid._replace(started=False))


# --- parameters ------------------------------------------------------------------------------


@pytest.fixture()
def loop(pendulum):
    """A configuration with distinct values everywhere and a state that has run."""
    cfg = make_config(pendulum, "pid")._replace(reference=0.05, stale_periods=4)
    state = LAW.initial_state(cfg)
    for k in range(20):
        state, _, _ = LAW.step(cfg, state, None, (0.02 * math.sin(0.4 * k),), 0.01)
    assert state.pid.started and state.pid.integrator != 0.0 and state.pid.derivative != 0.0
    return cfg, state


def test_the_parameter_table(loop):
    cfg, state = loop
    table = LAW.params(cfg)
    assert [(p.name, p.lo, p.hi, p.integer, p.zero_off, p.read_only) for p in table] == [
        ("PID_KP", 0.0, 1e6, False, False, False),
        ("PID_KI", 0.0, 1e6, False, False, False),
        ("PID_KD", 0.0, 1e6, False, False, False),
        ("PID_TF", 0.0, 10.0, False, False, False),
        ("PID_REF", -1e6, 1e6, False, False, False),
        ("PID_STALE_PER", 1.0, 1000.0, True, False, False),
    ]
    values = [p.get(cfg, state) for p in table]
    assert values == [140.948, 191.699, 19.6442, 0.01, 0.05, 4.0]
    assert type(values[-1]) is float


@pytest.mark.parametrize(("name", "field", "retuned"), [
    ("PID_KP", "kp", True), ("PID_KD", "kd", True),
    ("PID_KI", "ki", False),  # the integrator holds Ki already multiplied in
    ("PID_TF", "tf", False),  # the filter's state is kept for the new constant
])
def test_a_gain_set_changes_that_gain_and_retunes(loop, name, field, retuned):
    cfg, state = loop
    value = getattr(cfg.gains, field) * 1.5
    new_cfg, new_state = LAW.apply_param(cfg, state, name, value)
    new_gains = cfg.gains._replace(**{field: value})
    assert new_cfg == cfg._replace(gains=new_gains)
    assert new_state == state._replace(pid=retune(cfg.gains, new_gains, cfg.limits, state.pid))
    assert (new_state.pid != state.pid) == retuned


def test_a_gain_set_is_bumpless(loop):
    cfg, state = loop
    new_cfg, new_state = LAW.apply_param(cfg, state, "PID_KP", 3 * cfg.gains.kp)
    e = state.pid.prev_error
    _, kept = pid_step(new_cfg.gains, new_cfg.limits, new_state.pid, e, 0.0, 0.01)
    _, old = pid_step(cfg.gains, cfg.limits, state.pid, e, 0.0, 0.01)
    assert kept.output == pytest.approx(old.output, abs=1e-9)
    _, naive = pid_step(new_cfg.gains, cfg.limits, state.pid, e, 0.0, 0.01)
    assert abs(naive.output - old.output) > 0.1


def test_the_reference_and_stale_periods_sets(loop):
    cfg, state = loop
    new_cfg, new_state = LAW.apply_param(cfg, state, "PID_REF", -0.2)
    assert new_cfg == cfg._replace(reference=-0.2) and new_state is state
    new_cfg, new_state = LAW.apply_param(cfg, state, "PID_STALE_PER", 7.0)
    assert new_cfg == cfg._replace(stale_periods=7) and new_state is state
    assert type(new_cfg.stale_periods) is int


def test_an_unknown_parameter_is_a_key_error(loop):
    cfg, state = loop
    with pytest.raises(KeyError, match="RR_KP"):
        LAW.apply_param(cfg, state, "RR_KP", 1.0)


def test_every_parameter_round_trips(loop):
    cfg, state = loop
    for p in LAW.params(cfg):
        value = float(round(p.lo + (p.hi - p.lo) / 3)) if p.integer else p.lo + (p.hi - p.lo) / 3
        new_cfg, new_state = LAW.apply_param(cfg, state, p.name, value)
        assert p.get(new_cfg, new_state) == value, p.name


# --- the info record -------------------------------------------------------------------------


def test_info_of_a_step_that_ran(pendulum):
    cfg = make_config(pendulum, "pid")._replace(sign=-1)
    state = PidLoopState(steps=12, failsafe="theta not finite", outputs=(0.0,))
    detail = PidInfo(error=0.1, p=1.0, i=0.5, d=-0.25, output_raw=30.0, output=20.0,
                     saturated=True, valid=True)
    info = LAW.info(cfg, state, 5_000_000, 9, (0.3,), (detail, 0.4), (-20.0,), "ignored")
    assert info == PidControlInfo(seq=12, sample_seq=9, t_ns=5_000_000, reference=0.4,
                                  measurement=0.3, error=0.1, p=1.0, i=0.5, d=-0.25,
                                  output_raw=-30.0, outputs=(-20.0,), saturated=True,
                                  failsafe="")
    assert LAW.commands_of(info) == (-20.0,)
    assert PidControlInfo.decode(info.encode()) == info


def test_info_while_the_law_does_not_run(tpvtol):
    section = dataclasses.replace(_section(scn.load("pendulum"), measure="gyro_rad_s"),
                                  output=1, reference=0.5)
    cfg = LAW.configure(tpvtol, section=section)
    state = PidLoopState(pid=PidState(integrator=0.7), steps=3, failsafe="held",
                         outputs=(0.0, 0.0, 0.0))
    info = LAW.info(cfg, state, 7, 2, None, None, (1.0, 2.0, 3.0))
    assert (info.seq, info.sample_seq, info.t_ns) == (3, 2, 7)
    assert (info.p, info.i, info.d) == (0.0, 0.7, 0.0)
    assert math.isnan(info.error) and math.isnan(info.measurement)
    assert info.output_raw == 2.0  # the output the law drives, as sent
    assert info.outputs == (1.0, 2.0, 3.0) and not info.saturated
    assert info.reference == 0.5  # no step yet: the fixed reference
    assert info.failsafe == "held"  # the state's, when none is given
    # a reference the last step computed, a measurement, a failsafe given
    info = LAW.info(cfg, state._replace(reference=-0.1), 7, 2, (0.2,), None, (1.0, 2.0, 3.0),
                    "gyro_rad_s not finite")
    assert info.reference == -0.1 and info.measurement == 0.2
    assert info.failsafe == "gyro_rad_s not finite"


# --- the shared math: retune's branches, the gain schedule ------------------------------------


def _run(gains, limits, n=10):
    state = PidState()
    for k in range(n):
        state, _ = pid_step(gains, limits, state, 0.0, 0.1 - 0.003 * k, 0.01)
    return state


def test_retune_rescales_the_filtered_derivative_to_the_new_kd():
    old, limits = PidGains(1.0, 0.5, kd=0.2, tf=0.05), PidLimits(10.0)
    s = _run(old, limits)
    assert s.derivative != 0.0
    t = retune(old, old._replace(kd=0.6), limits, s)
    assert t.derivative == pytest.approx(3.0 * s.derivative, rel=1e-12)
    assert t.integrator == pytest.approx(s.integrator + s.derivative - t.derivative, rel=1e-12)
    assert (t.prev_error, t.output, t.started) == (s.prev_error, s.output, True)
    # from no derivative the filter starts at zero
    pi = PidGains(1.0, 0.5)
    s = _run(pi, limits)
    assert retune(pi, pi._replace(kd=0.4), limits, s).derivative == 0.0


@pytest.mark.parametrize("change", [{"tf": 0.1}, {"form": "thesis"}])
def test_retune_keeps_the_filter_when_its_constant_or_form_changes(change):
    old, limits = PidGains(1.0, 0.5, kd=0.2, tf=0.05), PidLimits(10.0)
    s = _run(old, limits)
    assert retune(old, old._replace(**change), limits, s).derivative == s.derivative
    # and drops it with the derivative
    t = retune(old, old._replace(kd=0.0, **change), limits, s)
    assert t.derivative == 0.0
    assert t.integrator == pytest.approx(s.integrator + s.derivative, rel=1e-12)


def test_retune_takes_up_the_p_term_at_the_last_error():
    old, limits = PidGains(1.0, 0.5), PidLimits(10.0)
    s = _run(old, limits)
    t = retune(old, old._replace(kp=3.0), limits, s)
    assert t.integrator == pytest.approx(s.integrator - 2.0 * s.prev_error, rel=1e-12)


def test_retune_clamps_the_integrator_unless_anti_windup_is_none():
    old = PidGains(100.0, 0.5)
    s = _run(old, PidLimits(1e6))
    new = old._replace(kp=0.0)  # the integrator would take up 100 * e, beyond the limit
    assert s.prev_error < -0.05
    assert retune(old, new, PidLimits(1.0), s).integrator == -1.0
    assert retune(old, new, PidLimits(1.0, "clamp"), s).integrator == -1.0
    free = retune(old, new, PidLimits(1.0, "none"), s)
    assert free.integrator == pytest.approx(s.integrator + 100.0 * s.prev_error, rel=1e-12)


def test_retune_refuses_a_non_finite_result():
    old = PidGains(1.0, 0.5)
    s = _run(old, PidLimits(1.0, "none"))
    assert retune(old, old._replace(kp=math.inf), PidLimits(1.0, "none"), s) is s


@pytest.mark.parametrize(("measurement", "dt"), [(math.nan, 0.01), (0.0, 0.0), (0.0, math.nan)])
def test_a_step_it_cannot_take_leaves_the_state_and_says_nothing_moved(measurement, dt):
    g, limits = PidGains(1.0, 0.5), PidLimits(10.0)
    s = _run(g, limits)
    new, info = pid_step(g, limits, s, 0.25, measurement, dt)
    assert new is s
    assert info[1:6] == (0.0,) * 5 and info[6] is False and info[7] is False
    assert math.isnan(info.error) if math.isnan(measurement) else info.error == 0.25


def test_the_thesis_derivative_is_kd_over_tf_times_the_rate():
    g, limits = PidGains(0.0, 0.0, kd=0.3, tf=0.1, form="thesis"), PidLimits(100.0)
    s, _ = pid_step(g, limits, PidState(), 0.0, -0.1, 0.01)
    _, info = pid_step(g, limits, s, 0.0, -0.2, 0.01)
    assert info.d == pytest.approx(0.3 / 0.1 * (0.2 - 0.1) / 0.01, rel=1e-12)


def test_the_schedule_between_points_and_with_a_zero_gain():
    from flightsw.laws.pid import GainSchedule, _log_lerp, scheduled_gains

    s = GainSchedule((100.0, 200.0, 400.0), (4.0, 2.0, 1.0), (0.0, 1.0, 3.0))
    assert scheduled_gains(s, 200.0) == pytest.approx((2.0, 1.0), rel=1e-15)
    kp, ki = scheduled_gains(s, 141.42135623730951)  # halfway in log qbar
    assert kp == pytest.approx(2.0 * math.sqrt(2.0), rel=1e-12)
    assert ki == pytest.approx(0.5, rel=1e-12)  # from 0: a straight line
    kp, ki = scheduled_gains(s, 300.0)
    f = math.log(1.5) / math.log(2.0)
    assert kp == pytest.approx(2.0 * 0.5 ** f, rel=1e-12)
    assert ki == pytest.approx(1.0 * 3.0 ** f, rel=1e-12)
    assert scheduled_gains(s, 400.0) == (1.0, 3.0) and scheduled_gains(s, 100.0) == (4.0, 0.0)
    assert scheduled_gains(s, -5.0) == (4.0, 0.0)
    assert _log_lerp(2.0, 0.0, 0.25) == 1.5 and _log_lerp(0.0, 2.0, 0.25) == 0.5
    assert _log_lerp(-1.0, 1.0, 0.5) == 0.0
    # at the last point its own gains, not the last segment's end (6.43 (1.87 / 6.43) is not
    # 1.87 in floating point)
    last = GainSchedule((100.0, 200.0), (6.43, 1.87), (1.0, 1.0))
    assert scheduled_gains(last, 200.0) == (1.87, 1.0)


def test_a_long_schedule_interpolates_in_the_segment_around_the_value():
    from flightsw.laws.pid import GainSchedule, scheduled_gains

    qs = (100.0, 200.0, 400.0, 800.0, 1600.0)
    s = GainSchedule(qs, (1.0, 2.0, 4.0, 8.0, 16.0), (5.0, 4.0, 3.0, 2.0, 1.0))
    for i in range(len(qs) - 1):
        mid = math.sqrt(qs[i] * qs[i + 1])  # halfway in log qbar
        kp, ki = scheduled_gains(s, mid)
        assert kp == pytest.approx(s.kp[i] * math.sqrt(2.0), rel=1e-12)
        assert ki == pytest.approx(s.ki[i] * math.sqrt(s.ki[i + 1] / s.ki[i]), rel=1e-12)
