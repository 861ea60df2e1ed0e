"""Fixed-condition identification runs (thesis tables 4.1 and 4.2) through the plant."""

from __future__ import annotations

import json
import math

import pytest

from bridge import scenario as scn
from bridge.fixed_runs import TABLE_4_1, TABLE_4_2, average, fixed_scenario, identify_points
from plant_server.dynamics import Plant

from sitl_helpers import arc_sitl, scenario_copy


@pytest.fixture(scope="module")
def points(tmp_path_factory):
    out = tmp_path_factory.mktemp("fixed")
    return identify_points(scn.load("vanguard"), out)


def test_each_point_identifies_as_the_thesis_table_4_2(points):
    assert len(points) == 6
    for r, (a_thesis, tau_thesis) in zip(points, TABLE_4_2, strict=True):
        m = r.model
        assert m.fit_r2 > 0.9999
        assert m.unit_deg == 5.0
        # the run recovers the scenario's own roll model ...
        assert m.gain == pytest.approx(r.predicted_gain, rel=0.01)
        assert m.tau_s == pytest.approx(r.predicted_tau_s, rel=0.01)
        # ... which is the thesis's table (the sign is the fins' sense, which it leaves out)
        assert m.gain < 0
        assert abs(m.gain) == pytest.approx(a_thesis, rel=0.015)
        assert m.tau_s == pytest.approx(tau_thesis, rel=0.015)


def test_the_average_time_constant_is_the_thesis_s_but_not_its_gain(points):
    gain, tau = average(points)
    assert tau == pytest.approx(368.2, rel=0.01)
    assert abs(gain) / 811.5 > 5.0  # the thesis's averaged gain is far below its own table


def test_a_fixed_condition_holds_speed_height_and_qbar():
    sc = fixed_scenario(scn.load("vanguard"), *TABLE_4_1[1])
    plant = Plant(sc)
    plant.advance(math.radians(5), 2000)
    truth = plant.truth()
    assert (truth.altitude_m, truth.downrange_m) == (0.0, 0.0)
    assert truth.speed_m_s == 198.4 and truth.qbar_pa == 23372.0 and truth.mass_kg == 5.0
    assert truth.roll_rate_rad_s < -100  # and it rolls


def test_a_point_log_reads_like_any_other(points):
    r = arc_sitl("identify", str(points[1].log), "--unit-deg", "5", "--no-offset", "--json")
    assert r.returncode == 0, r.stderr
    model = json.loads(r.stdout)
    assert model["gain"] == pytest.approx(points[1].predicted_gain, rel=0.01)
    assert model["tau_s"] == pytest.approx(points[1].predicted_tau_s, rel=0.01)


def test_the_command_prints_the_table(tmp_path):
    r = arc_sitl("identify", "--fixed-points", "--out-dir", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert [p["qbar_pa"] for p in out["points"]] == [q for _, _, q in TABLE_4_1]
    assert out["average"]["tau_s"] == pytest.approx(368.2, rel=0.01)
    assert len(list(tmp_path.glob("*.mcap"))) == 6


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
