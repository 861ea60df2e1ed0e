"""Unit tests of the roll law's runtime (``flightsw/laws/roll.py``, ``RollLaw``): the rules its
``[controller]`` section is checked against, its parameter table and the info record of a
step. The loop itself is tested in ``tests/test_controller.py``, the parameter protocol in
``tests/test_params.py``."""

from __future__ import annotations

import dataclasses
import math
import re

import pytest

from bridge.wire import scenario as scn
from bridge.wire.scenario import ScenarioError
from flightsw.core import make_config
from flightsw.laws.pid import PidInfo
from flightsw.laws.roll import LAW, ControlInfo, LoopState


@pytest.fixture(scope="module")
def ksp():
    return scn.load("ksp")


def _section(sc, **fields):
    return dataclasses.replace(sc.controller, **fields)


SCHEDULE = {"kp": None, "ki": None, "schedule_qbar_pa": [100.0, 1000.0],
            "schedule_kp": [1.0, 0.1], "schedule_ki": [0.5, 0.05]}
TOGETHER = ("[x] schedule_qbar_pa: schedule_qbar_pa, schedule_kp and schedule_ki must be given "
            "together, of the same length, two points or more")


@pytest.mark.parametrize(("fields", "message"), [
    ({**SCHEDULE, "schedule_ki": [0.5]}, TOGETHER),
    ({**SCHEDULE, "schedule_kp": [1.0, 0.5, 0.1]}, TOGETHER),
    ({**SCHEDULE, "schedule_qbar_pa": [100.0], "schedule_kp": [1.0], "schedule_ki": [1.0]},
     TOGETHER),
    ({"schedule_kp": [1.0, 0.1]}, TOGETHER),
    ({**SCHEDULE, "schedule_qbar_pa": [0.0, 1000.0]},
     "[x] schedule_qbar_pa: must be positive and increasing"),
    ({**SCHEDULE, "schedule_qbar_pa": [100.0, 100.0]},
     "[x] schedule_qbar_pa: must be positive and increasing"),
    ({**SCHEDULE, "schedule_ki": [0.5, -0.05]}, "[x] schedule_kp: gains must not be negative "
                                                "(the sign is [controller] sign)"),
    ({**SCHEDULE, "kp": 1.0}, "[x] kp: fixed gains (kp, ki) and a schedule (schedule_kp, "
                              "schedule_ki): give one"),
    ({**SCHEDULE, "ki": 1.0}, "[x] kp: fixed gains (kp, ki) and a schedule (schedule_kp, "
                              "schedule_ki): give one"),
    ({"gyro_unit": "rpm"}, "[x] gyro_unit: must be 'rad/s' or 'deg/s', got 'rpm'"),
    ({"gyro_roll_axis": "x"}, "[x] gyro_roll_axis: must be one of ('+x', '-x', '+y', '-y', "
                              "'+z', '-z'), got 'x'"),
    ({"stale_periods": 0}, "[x] stale_periods: must be at least 1"),
    ({"max_valid_rate_rad_s": 0.0}, "[x] max_valid_rate_rad_s: must be positive"),
    ({"output_rate_limit_deg_s": 0.5}, "[x] output_rate_limit_deg_s: must be 0 (none) or at "
                                       "least 1 deg/s (slower would freeze the fins where "
                                       "they are)"),
    ({"output_rate_limit_deg_s": -1.0}, "[x] output_rate_limit_deg_s: must be 0 (none) or at "
                                        "least 1 deg/s (slower would freeze the fins where "
                                        "they are)"),
    ({"kp": -1.0}, "[x] kp: must not be negative"),
    ({"ki": -1.0}, "[x] ki: must not be negative"),
    ({"kd": -1.0}, "[x] kd: must not be negative"),
    ({"tf": -1.0}, "[x] tf: must not be negative"),
    ({"sign": 0}, "[x] sign: must be +1 or -1"),
    ({"max_deflection_deg": 0.0}, "[x] max_deflection_deg: must be positive"),
])
def test_each_rule_names_its_field_and_why(ksp, fields, message):
    with pytest.raises(ScenarioError, match=f"^{re.escape('ksp.toml: ' + message)}$"):
        LAW.validate(ksp, _section(ksp, **fields), "[x]")


def test_the_edges_of_the_rules_are_accepted(ksp):
    LAW.validate(ksp, _section(ksp, **SCHEDULE), "[x]")
    LAW.validate(ksp, _section(ksp, **{**SCHEDULE, "schedule_qbar_pa": [0.5, 1000.0]}), "[x]")
    LAW.validate(ksp, _section(ksp, **{**SCHEDULE, "schedule_kp": [0.0, 0.0],
                                       "schedule_ki": [0.0, 0.0]}), "[x]")
    LAW.validate(ksp, _section(ksp, stale_periods=1, output_rate_limit_deg_s=1.0, kp=0.0,
                               ki=0.0, kd=0.0, tf=0.0, sign=-1, gyro_unit="deg/s",
                               gyro_roll_axis="-z", max_valid_rate_rad_s=1e-3,
                               max_deflection_deg=1e-3), "[x]")
    LAW.validate(ksp, _section(ksp, output_rate_limit_deg_s=0.0, sign=1), "[x]")


def test_the_parameter_table(ksp):
    cfg = make_config(ksp)._replace(output_rate=math.radians(90.0), stale_periods=5,
                                    max_valid=(12.0,), reference_rad_s=0.25)
    state = LoopState()
    rows = [(p.name, p.lo, p.hi, p.integer, p.zero_off, p.read_only) for p in LAW.params(cfg)]
    assert rows == [
        ("RR_KP", 0.0, 1000.0, False, False, False),
        ("RR_KI", 0.0, 1000.0, False, False, False),
        ("RR_KD", 0.0, 1000.0, False, False, False),
        ("RR_TF", 0.0, 10.0, False, False, False),
        ("RR_REF_RAD_S", -50.0, 50.0, False, False, False),
        ("RR_OUT_LIM_DEG", 0.1, ksp.fins.max_deflection_deg, False, False, False),
        ("RR_SLEW_DEG_S", 1.0, 100_000.0, False, True, False),
        ("RR_STALE_PER", 1.0, 1000.0, True, False, False),
        ("RR_MAX_RAD_S", 0.1, 1000.0, False, False, False),
    ]
    values = [p.get(cfg, state) for p in LAW.params(cfg)]
    g = cfg.gains
    assert values[:5] == [g.kp, g.ki, g.kd, g.tf, 0.25]
    assert values[5] == pytest.approx(min(ksp.controller.max_deflection_deg,
                                          ksp.fins.max_deflection_deg), rel=1e-12)
    assert values[6] == pytest.approx(90.0, rel=1e-12)
    assert values[7:] == [5.0, 12.0] and type(values[7]) is float
    # the gains shown are those in force: a schedule's, in the state
    flown = state._replace(gains=g._replace(kp=7.0, ki=8.0, kd=9.0, tf=0.5))
    assert [p.get(cfg, flown) for p in LAW.params(cfg)[:4]] == [7.0, 8.0, 9.0, 0.5]


def test_info_of_a_step_that_ran_and_of_one_that_did_not(ksp):
    cfg = make_config(ksp)
    scale = cfg.sign * cfg.output_scale_rad
    state = LoopState(steps=4, failsafe="held", outputs=(0.0, 0.0))
    detail = PidInfo(0.1, 0.2, 0.3, 0.4, 0.9, 0.8, True, True)
    info = LAW.info(cfg, state, 50, 3, (0.5,), detail, (0.01, 0.01), "given")
    assert info == ControlInfo(seq=4, sample_seq=3, t_ns=50,
                               reference_rad_s=cfg.reference_rad_s, measurement_rad_s=0.5,
                               error_rad_s=0.1, p=0.2, i=0.3, d=0.4, output_raw_rad=0.9 * scale,
                               output_rad=0.01, saturated=True, failsafe="")
    assert LAW.commands_of(info) == (0.01,)
    # a one-fin rocket's commands: the first fin's is the one reported
    assert LAW.info(cfg, state, 50, 3, (0.5,), detail, (0.01,), "given").output_rad == 0.01
    held = state._replace(pid=state.pid._replace(integrator=0.6))
    info = LAW.info(cfg, held, 60, 4, None, None, (0.0, 0.0))
    assert math.isnan(info.measurement_rad_s) and math.isnan(info.error_rad_s)
    assert (info.p, info.i, info.d, info.output_raw_rad) == (0.0, 0.6, 0.0, 0.0)
    assert not info.saturated and info.failsafe == "held"
    info = LAW.info(cfg, held, 60, 4, (0.2,), None, (0.0, 0.0), "gyro not finite")
    assert info.measurement_rad_s == 0.2 and info.failsafe == "gyro not finite"


def test_the_attitude_integrates_the_measured_rate(ksp):
    cfg = make_config(ksp)
    prev = (3.0, 0.0, 0.0, 0.1, 0.0, 0.0)

    def shown(m):
        info = LAW.info(cfg, LoopState(), 0, 0, (m,), None, (0.0, 0.0))
        return LAW.attitude(cfg, info, prev, 0.5)

    assert shown(1.0) == (pytest.approx(3.5 - math.tau), 0.0, 0.0, 1.0, 0.0, 0.0)
    assert shown(-2.0) == (pytest.approx(2.0), 0.0, 0.0, -2.0, 0.0, 0.0)
    assert shown(math.nan) is prev


def test_the_noun_and_the_sensor(ksp):
    cfg = make_config(ksp)
    assert LAW.output_noun(cfg) == "fins"
    assert LAW.sensor_names(cfg) == (("gyro", "rad/s"),)
    assert LAW.initial_state(cfg) == LoopState(outputs=(0.0,) * ksp.fins.count)


# --- configure, step, override, refusals -----------------------------------------------------


def test_configure_builds_the_loop_from_the_section_and_its_preset(ksp):
    from flightsw.laws.pid import PidGains, PidLimits
    from flightsw.laws.roll import KSP_UNIT_RAD

    section = _section(ksp, max_deflection_deg=8.0, gyro_unit="deg/s", gyro_roll_axis="-y",
                       stale_periods=6, max_valid_rate_rad_s=9.0, output_rate_limit_deg_s=45.0,
                       kd=0.25, sign=-1, reference_rad_s=0.5)
    cfg = LAW.configure(ksp, section=section, anti_windup="clamp")
    assert cfg.law is LAW and cfg.controller == "pi-ksp"
    assert cfg.gains == PidGains(1.11, 0.666, 0.25, 0.0)
    assert cfg.limits == PidLimits(pytest.approx(math.radians(8.0) / KSP_UNIT_RAD), "clamp")
    assert (cfg.gyro_axis, cfg.gyro_scale) == (1, pytest.approx(-math.pi / 180))
    assert (cfg.sign, cfg.output_scale_rad, cfg.reference_rad_s) == (-1, KSP_UNIT_RAD, 0.5)
    assert (cfg.control_period_ns, cfg.nominal_dt_s) == (10_000_000, pytest.approx(0.01))
    assert (cfg.stale_periods, cfg.max_valid) == (6, (9.0,))
    assert cfg.max_valid_rate_rad_s == 9.0
    assert cfg.output_rate == pytest.approx(math.radians(45.0)) == cfg.output_rate_rad_s
    assert (cfg.n_fins, cfg.fin_limit_deg) == (2, 10.0)
    assert (cfg.fixed_fin_rad, cfg.schedule, cfg.fixed_fin_from_ns) == (None, None, 0)
    # the smaller of the controller's and the fins' deflection
    wide = LAW.configure(ksp, section=_section(ksp, max_deflection_deg=30.0))
    assert wide.limits.output_limit == pytest.approx(math.radians(10.0) / KSP_UNIT_RAD)
    assert LAW.configure(ksp, preset="pi-vanguard").controller == "pi-vanguard"


def test_configure_holds_a_fixed_fin_within_the_limit(ksp):
    cfg = LAW.configure(ksp, preset="open-loop", fin_deg=25.0, step_at_s=1.5)
    assert cfg.fixed_fin_rad == pytest.approx(math.radians(10.0))
    assert cfg.fixed_fin_from_ns == 1_500_000_000
    assert LAW.configure(ksp, preset="open-loop", fin_deg=-25.0).fixed_fin_rad == \
        pytest.approx(-math.radians(10.0))
    assert LAW.configure(ksp, preset="open-loop", fin_deg=3.0, step_at_s=0.0).fixed_fin_rad \
        == pytest.approx(math.radians(3.0))
    assert not LAW.slews(cfg) and LAW.slews(make_config(ksp))


@pytest.mark.parametrize(("options", "message"), [
    ({"gyro": 1}, "the roll law takes no gyro"),
    ({"preset": "pid-ksp-thesis", "tf_zero": True},
     "controller 'pid-ksp-thesis': the thesis's derivative (Kd/Tf) de/dt needs tf > 0, got 0.0"),
    ({"fin_deg": 2.0}, "a fixed fin deflection goes with --controller open-loop, not pi-ksp"),
    ({"preset": "open-loop", "fin_deg": 2.0, "step_at_s": -1.0},
     "a step time goes with a fixed fin deflection (--fin-deg) and is a time >= 0 s, got -1.0"),
    ({"anti_windup": "soft"}, "anti-windup must be one of ('none', 'clamp', 'conditional'), "
                              "got 'soft'"),
])
def test_configure_refuses_what_it_cannot_fly(ksp, options, message):
    sc, options = ksp, dict(options)  # the parameter's dict is shared by every run of the test
    if options.pop("tf_zero", False):
        sc = dataclasses.replace(ksp, controller=_section(ksp, tf=0.0))
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        LAW.configure(sc, **options)


def test_the_schedule_comes_from_the_section_or_the_preset(ksp):
    from flightsw.laws.pid import GainSchedule
    from flightsw.laws.roll import _schedule, get

    scheduled = get("pi-vanguard-scheduled")
    c = _section(ksp)
    assert _schedule(c, "pi-vanguard-scheduled", scheduled.schedule) is scheduled.schedule
    assert _schedule(_section(ksp, kp=1.0), "x", scheduled.schedule) is None
    assert _schedule(_section(ksp, ki=1.0), "x", scheduled.schedule) is None
    own = _section(ksp, **SCHEDULE)
    assert _schedule(own, "pi-ksp", None) == GainSchedule((100.0, 1000.0), (1.0, 0.1),
                                                          (0.5, 0.05))
    with pytest.raises(ValueError, match="^a gain schedule needs a controller, not open-loop$"):
        _schedule(own, "open-loop", None)


def test_a_step_drives_every_fin_with_the_sign_and_scale(ksp):
    from plant_server.vehicles.rocket import ImuSample

    cfg = LAW.configure(ksp, section=_section(ksp, sign=-1, gyro_roll_axis="+z"))
    sample = ImuSample(seq=0, t_ns=0, gyro=(9.0, 9.0, 0.2), accel=(0.0, 0.0, 0.0),
                       baro_alt_m=0.0)
    y = LAW.measure(cfg, sample)
    assert y == (0.2,)
    state, fins, info = LAW.step(cfg, LAW.initial_state(cfg), sample, y, 0.01)
    assert fins == (pytest.approx(-cfg.output_scale_rad * info.output),) * 2
    assert info.error == -0.2 and state.gains is None and state.pid.started
    assert LAW.resume(cfg, state) == state._replace(pid=state.pid._replace(started=False))


def test_a_fixed_fin_is_neutral_before_its_time(ksp):
    from plant_server.vehicles.rocket import ImuSample

    cfg = LAW.configure(ksp, preset="open-loop", fin_deg=4.0, step_at_s=0.02)

    def fin(t_ns):
        s = ImuSample(seq=0, t_ns=t_ns, gyro=(1.0, 0.0, 0.0), accel=(0.0, 0.0, 0.0),
                      baro_alt_m=0.0)
        return LAW.step(cfg, LAW.initial_state(cfg), s, (1.0,), 0.01)[1]

    assert fin(19_999_999) == (0.0, 0.0)
    assert fin(20_000_000) == (pytest.approx(math.radians(4.0)),) * 2


def test_override_replaces_one_gain(ksp):
    cfg = make_config(ksp, "pi-vanguard-scheduled")
    assert cfg.schedule is not None
    for name in ("kp", "ki"):  # a fixed Kp or Ki: the schedule is not flown
        new = LAW.override(cfg, name, 3.0)
        assert getattr(new.gains, name) == 3.0 and new.schedule is None
    for name in ("kd", "tf"):
        new = LAW.override(cfg, name, 0.5)
        assert getattr(new.gains, name) == 0.5 and new.schedule is cfg.schedule
    with pytest.raises(ValueError, match="^the roll law takes no gain 'gain'$"):
        LAW.override(cfg, "gain", 1.0)


def test_the_laws_own_refusals(ksp):
    sched = make_config(ksp, "pi-vanguard-scheduled")
    assert LAW.refuse_param(sched, "RR_KP", 1.0) == (
        "RR_KP follows the gain schedule", "PARAM_SET refused RR_KP: set by the schedule")
    assert LAW.refuse_param(sched, "RR_KI", 1.0)[0] == "RR_KI follows the gain schedule"
    assert LAW.refuse_param(sched, "RR_KD", 1.0) == ("", "")
    fixed = make_config(ksp)
    assert LAW.refuse_param(fixed, "RR_KP", 1.0) == ("", "")
    thesis = make_config(ksp, "pid-ksp-thesis")
    assert LAW.refuse_param(thesis, "RR_TF", 0.0) == (
        "RR_TF must be > 0 for the thesis PID", "PARAM_SET refused RR_TF: must be > 0 (thesis)")
    assert LAW.refuse_param(thesis, "RR_TF", 0.1) == ("", "")
    assert LAW.refuse_param(make_config(ksp, "pid-ksp"), "RR_TF", 0.0) == ("", "")


def test_the_parameter_sets(ksp):
    cfg, state = make_config(ksp), LoopState()
    new, s = LAW.apply_param(cfg, state, "RR_OUT_LIM_DEG", 5.0)
    assert new.limits.output_limit * cfg.output_scale_rad == pytest.approx(math.radians(5.0))
    assert new.limits.anti_windup == cfg.limits.anti_windup and s is state
    assert LAW.apply_param(cfg, state, "RR_SLEW_DEG_S", 90.0)[0].output_rate == \
        pytest.approx(math.pi / 2)
    assert LAW.apply_param(cfg, state, "RR_REF_RAD_S", 0.3)[0].reference_rad_s == 0.3
    assert LAW.apply_param(cfg, state, "RR_MAX_RAD_S", 4.0)[0].max_valid == (4.0,)
    stale = LAW.apply_param(cfg, state, "RR_STALE_PER", 8.0)[0].stale_periods
    assert stale == 8 and type(stale) is int
    with pytest.raises(KeyError, match="PID_KP"):
        LAW.apply_param(cfg, state, "PID_KP", 1.0)
    # a gain set on fixed gains leaves the state's gains alone (None)
    new, s = LAW.apply_param(cfg, state, "RR_KD", 0.2)
    assert new.gains.kd == 0.2 and s.gains is None


def test_configure_names_every_option_it_does_not_take(ksp):
    with pytest.raises(ValueError, match="^the roll law takes no gyro, wind$"):
        LAW.configure(ksp, wind=1, gyro=2)


def test_the_sections_own_gains_replace_the_presets(ksp):
    from flightsw.laws.pid import PidGains

    cfg = LAW.configure(ksp, section=_section(ksp, kp=2.0, ki=0.3, tf=0.05))
    assert cfg.gains == PidGains(2.0, 0.3, 0.0, 0.05)
    with pytest.raises(ValueError, match="^a gain schedule needs a controller, not open-loop$"):
        LAW.configure(ksp, section=_section(ksp, **SCHEDULE), preset="open-loop")


def test_a_scheduled_step_flies_the_gains_at_its_dynamic_pressure_without_a_kick(ksp):
    from types import SimpleNamespace

    from flightsw.laws.pid import pid_step, retune

    cfg = LAW.configure(ksp, section=_section(ksp, **SCHEDULE))

    def at(qbar_pa):
        return SimpleNamespace(t_ns=0, diff_pressure_pa=qbar_pa)

    one, _, _ = LAW.step(cfg, LAW.initial_state(cfg), at(100.0), (0.3,), 0.01)
    assert one.gains == cfg.gains._replace(kp=1.0, ki=0.5) and one.pid.started
    two, fins, info = LAW.step(cfg, one, at(1000.0), (0.3,), 0.01)
    assert two.gains == cfg.gains._replace(kp=0.1, ki=0.05)
    # the integrator took up the change of the P term before the step ran with the new gains
    taken_up = retune(one.gains, two.gains, cfg.limits, one.pid)
    assert taken_up.integrator != one.pid.integrator
    pid, expected = pid_step(two.gains, cfg.limits, taken_up, cfg.reference_rad_s, 0.3, 0.01)
    assert (two.pid, info) == (pid, expected)
    assert fins == (cfg.sign * expected.output * cfg.output_scale_rad,) * cfg.n_fins
