"""The gain-scheduled PI: its interpolation, the loop's bumpless gain changes, the scenario's
schedule fields, and the design command that makes the schedule from identified points."""

from __future__ import annotations

import json
import math

import pytest

from bridge.tools.schedule import design_schedule, points_from_identification
from bridge.wire import scenario as scn
from flightsw import core
from flightsw.laws import roll as presets
from flightsw.laws.pid import GainSchedule, scheduled_gains
from plant_server.vehicles.rocket import ImuSample

from sitl_helpers import arc_sitl, read_messages, scenario_copy

SCHED = GainSchedule((100.0, 1000.0, 10000.0), (1.0, 0.1, 0.01), (2.0, 0.2, 0.02))


def test_gains_at_the_points_and_held_beyond_them():
    for q, kp, ki in zip(*SCHED, strict=True):
        assert scheduled_gains(SCHED, q) == pytest.approx((kp, ki))
    assert scheduled_gains(SCHED, 10.0) == (1.0, 2.0)
    assert scheduled_gains(SCHED, 0.0) == (1.0, 2.0)
    assert scheduled_gains(SCHED, math.nan) == (1.0, 2.0)
    assert scheduled_gains(SCHED, 1e6) == (0.01, 0.02)


def test_between_points_a_1_over_qbar_law_is_exact():
    for q in (150.0, 316.0, 999.0, 4321.0):
        kp, ki = scheduled_gains(SCHED, q)
        assert kp == pytest.approx(100.0 / q, rel=1e-12)
        assert ki == pytest.approx(200.0 / q, rel=1e-12)


def sample(k: int, p_deg_s: float, qbar: float) -> ImuSample:
    return ImuSample(seq=k, t_ns=k * 10_000_000, gyro=(p_deg_s, 0.0, 0.0),
                     accel=(0.0, 0.0, 0.0), baro_alt_m=0.0, diff_pressure_pa=qbar)


def test_the_loop_follows_qbar_without_a_kick():
    sc = scn.load("vanguard")
    cfg = core.make_config(sc, "pi-vanguard-scheduled")
    assert cfg.schedule == presets.get("pi-vanguard-scheduled").schedule
    state = core.initial_state(cfg)
    fins = []
    for k in range(50):
        qbar = 2561.0 if k < 25 else 23372.0  # a step in qbar: Kp falls by 9x at once
        state, (fin, *_), info, _ = core.control_step(cfg, state, sample(k, 5.0, qbar))
        fins.append(fin)
    assert state.gains.kp == pytest.approx(cfg.schedule.kp[-1])
    # the same error before and after: the command moves by the integral only, no jump
    steps = [abs(b - a) for a, b in zip(fins, fins[1:], strict=False)]
    assert max(steps[20:30]) < 2 * max(steps[10:20])
    # and with a fixed-gain preset the state carries no gains
    state, *_ = core.control_step(core.make_config(sc, "pi-vanguard"), core.initial_state(cfg),
                                  sample(0, 5.0, 2561.0))
    assert state.gains is None


def test_a_scenario_schedule_replaces_the_preset_s(tmp_path):
    path = scenario_copy(tmp_path, lambda t: t.replace(
        "[controller]\n", "[controller]\nschedule_qbar_pa = [100.0, 1000.0]\n"
        "schedule_kp = [1.0, 0.1]\nschedule_ki = [0.5, 0.05]\n"))
    cfg = core.make_config(scn.load(str(path)))
    assert cfg.schedule == GainSchedule((100.0, 1000.0), (1.0, 0.1), (0.5, 0.05))


@pytest.mark.parametrize(("fields", "match"), [
    ("schedule_qbar_pa = [100.0, 1000.0]\nschedule_kp = [1.0]\nschedule_ki = [0.5, 0.05]\n",
     r"\[controller\] schedule_qbar_pa: .* same length"),
    ("schedule_qbar_pa = [1000.0, 100.0]\nschedule_kp = [1.0, 0.1]\nschedule_ki = [1.0, 0.1]\n",
     r"\[controller\] schedule_qbar_pa: must be positive and increasing"),
    ("schedule_qbar_pa = [100.0, 1000.0]\nschedule_kp = [1.0, -0.1]\n"
     "schedule_ki = [1.0, 0.1]\n", r"\[controller\] schedule_kp: gains must not be negative"),
    ("schedule_qbar_pa = [100.0, 'x']\nschedule_kp = [1.0, 0.1]\nschedule_ki = [1.0, 0.1]\n",
     r"schedule_qbar_pa"),
])
def test_a_bad_schedule_names_the_field(tmp_path, fields, match):
    path = scenario_copy(tmp_path, lambda t: t.replace("[controller]\n", "[controller]\n" + fields))
    with pytest.raises(scn.ScenarioError, match=match):
        scn.load(str(path))


@pytest.fixture
def identified(fixed_points):
    return fixed_points[1]


@pytest.mark.parametrize(("preset", "overshoot", "settling"), [
    ("pi-vanguard-scheduled", 7.0, 1.2),  # the default's; the other two: -m slow
    pytest.param("pi-vanguard-slow-scheduled", 5.0, 2.0, marks=pytest.mark.slow),
    pytest.param("pi-vanguard-strong-scheduled", 15.0, 2.2, marks=pytest.mark.slow)])
def test_the_design_command_makes_the_presets_schedules(identified, preset, overshoot,
                                                        settling):
    r = arc_sitl("design", "schedule", "--points", str(identified), "--overshoot",
                 str(overshoot), "--settling", str(settling), "--json")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["points"]
    want = presets.get(preset).schedule
    assert [p["qbar_pa"] for p in rows] == list(want.qbar_pa)
    assert [p["kp"] for p in rows] == pytest.approx(want.kp, rel=1e-4)
    assert [p["ki"] for p in rows] == pytest.approx(want.ki, rel=1e-4)
    assert all(p["achieved_overshoot_pct"] == pytest.approx(overshoot, abs=0.05) for p in rows)


def test_formulas_keep_kp_and_raise_ki():
    pts = [(194.0, 10071.0, 1143.0), (23372.0, 102647.0, 96.9)]
    met, raw = design_schedule(pts, 7.0, 1.2), design_schedule(pts, 7.0, 1.2, formulas=True)
    for a, b in zip(met, raw, strict=True):
        assert a.kp == pytest.approx(b.kp) and b.ki > 3 * a.ki
        assert b.achieved_overshoot_pct > 20.0


def test_points_that_are_not_an_identification_are_refused(tmp_path):
    with pytest.raises(ValueError, match="identify --fixed-points"):
        points_from_identification({"points": [{"qbar_pa": 1.0}]})
    bad = tmp_path / "x.json"
    bad.write_text('{"points": []}')
    r = arc_sitl("design", "schedule", "--points", str(bad), "--overshoot", "7",
                 "--settling", "1.2")
    assert r.returncode == 2 and "two identified points" in r.stderr


@pytest.mark.integration
def test_a_three_process_flight_schedules_on_the_pitot_over_zenoh(tmp_path):
    out = tmp_path / "run"
    r = arc_sitl("run", "--controller", "pi-vanguard-scheduled", "--out", str(out))
    assert r.returncode == 0, r.stderr
    msgs = read_messages(out / "flight.mcap")
    imu = [json.loads(d) for _, d in msgs["arc/plant/sensors/imu"]]
    assert max(s["diff_pressure_pa"] for s in imu) > 20000.0
    control = [json.loads(d) for _, d in msgs["arc/fsw/control"]]
    assert len(control) > 1000 and not any(step["saturated"] for step in control)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["max_abs_roll_rate_rad_s"] < 0.6
    # the gains came from the samples alone, so the log re-flies bit for bit
    r = arc_sitl("replay", str(out / "flight.mcap"), "--verify")
    assert r.returncode == 0 and "bit for bit" in r.stdout, r.stdout + r.stderr
