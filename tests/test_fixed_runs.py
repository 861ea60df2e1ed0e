"""Fixed-condition identification runs (thesis tables 4.1 and 4.2) through the plant."""

from __future__ import annotations

import json
import math

import pytest

from bridge.tools.fixed_runs import TABLE_4_1, TABLE_4_2, average, fixed_scenario, identify_points
from bridge.wire import scenario as scn
from plant_server.vehicles._rocket_plant import RocketPlant as Plant

from sitl_helpers import arc_sitl, scenario_copy


@pytest.fixture
def points(fixed_points):
    return fixed_points[0]["points"]


def test_each_point_identifies_as_the_thesis_table_4_2(points):
    assert [(p["mass_kg"], p["speed_m_s"], p["qbar_pa"]) for p in points] == list(TABLE_4_1)
    for r, (a_thesis, tau_thesis) in zip(points, TABLE_4_2, strict=True):
        m = r["model"]
        assert m["fit_r2"] > 0.9999
        assert m["unit_deg"] == 5.0
        # the run recovers the scenario's own roll model ...
        assert m["gain"] == pytest.approx(r["predicted_gain"], rel=0.01)
        assert m["tau_s"] == pytest.approx(r["predicted_tau_s"], rel=0.01)
        # ... which is the thesis's table (the sign is the fins' sense, which it leaves out)
        assert m["gain"] < 0
        assert abs(m["gain"]) == pytest.approx(a_thesis, rel=0.015)
        assert m["tau_s"] == pytest.approx(tau_thesis, rel=0.015)
        assert r["thesis_gain"] == a_thesis


def test_the_average_time_constant_is_the_thesis_s_but_not_its_gain(fixed_points):
    avg = fixed_points[0]["average"]
    # the mean of the six identified points, each one different
    models = [p["model"] for p in fixed_points[0]["points"]]
    assert len({m["gain"] for m in models}) == len({m["tau_s"] for m in models}) == 6
    assert avg["gain"] == pytest.approx(sum(m["gain"] for m in models) / 6, rel=1e-12)
    assert avg["tau_s"] == pytest.approx(sum(m["tau_s"] for m in models) / 6, rel=1e-12)
    assert avg["tau_s"] == pytest.approx(368.2, rel=0.01)
    assert abs(avg["gain"]) / 811.5 > 5.0  # the thesis's averaged gain is far below its table
    assert len(list(fixed_points[1].parent.glob("*.mcap"))) == 6


def test_each_points_log_read_back_identifies_as_the_run_did(fixed_points):
    """The run identifies each point from the messages it wrote, not by reading its log back;
    the log, read as any log is, gives the same model to the last bit."""
    from bridge.tools.identify import fit, series

    logs_ = sorted(fixed_points[1].parent.glob("point*.mcap"), key=lambda p: int(p.stem[5]))
    assert len(logs_) == 6
    for log, point in zip(logs_, fixed_points[0]["points"], strict=True):
        model = fit(*series(log), "first", 5.0, offset=False)
        assert model.to_json() == point["model"], log.name


def test_a_fixed_condition_holds_speed_height_and_qbar():
    sc = fixed_scenario(scn.load("vanguard"), *TABLE_4_1[1])
    plant = Plant(sc)
    plant.advance((math.radians(5),), 2000)
    truth = plant.truth()
    assert (truth.altitude_m, truth.downrange_m) == (0.0, 0.0)
    assert truth.speed_m_s == 198.4 and truth.qbar_pa == 23372.0 and truth.mass_kg == 5.0
    assert truth.roll_rate_rad_s < -100  # and it rolls


def test_a_point_log_reads_like_any_other(points):
    r = arc_sitl("identify", points[1]["log"], "--unit-deg", "5", "--no-offset", "--json")
    assert r.returncode == 0, r.stderr
    model = json.loads(r.stdout)
    assert model["gain"] == pytest.approx(points[1]["predicted_gain"], rel=0.01)
    assert model["tau_s"] == pytest.approx(points[1]["predicted_tau_s"], rel=0.01)


def test_one_point_in_process_is_the_command_s(points, tmp_path):
    r = identify_points(scn.load("vanguard"), tmp_path, points=[TABLE_4_1[1]])[0]
    assert r.model.gain == pytest.approx(points[1]["model"]["gain"], rel=1e-9)
    assert r.model.tau_s == pytest.approx(points[1]["model"]["tau_s"], rel=1e-9)
    # and the average is the mean of the points' gains and time constants
    from dataclasses import replace

    other = replace(r, model=replace(r.model, gain=r.model.gain / 2, tau_s=3 * r.model.tau_s))
    assert average([r, other, other]) == pytest.approx(
        (2 / 3 * r.model.gain, 7 / 3 * r.model.tau_s), rel=1e-12)


def test_bad_fixed_conditions_name_the_field(tmp_path):
    bad = scenario_copy(tmp_path, lambda t: t + "\n[fixed_condition]\nmass_kg = 5.0\n"
                        "speed_m_s = 100.0\nqbar_pa = -3.0\n")
    with pytest.raises(scn.ScenarioError, match=r"\[fixed_condition\]"):
        scn.load(str(bad))
    ksp = scn.load("ksp")
    with pytest.raises(ValueError, match="physics roll model"):
        fixed_scenario(ksp, 5.0, 100.0, 1000.0)
    with pytest.raises(scn.ScenarioError, match=r"\[fixed_condition\] missing field 'qbar_pa'"):
        scn.load(str(scenario_copy(tmp_path, lambda t: t + "\n[fixed_condition]\nmass_kg = 5.0"
                                   "\nspeed_m_s = 100.0\n", name="b.toml")))
