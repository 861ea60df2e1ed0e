"""The thesis's controller study (SPEC section 4), flown again: its findings must show in the
numbers (docs/thesis-study.md, "The controller study on the KSP rocket" and "The Vanguard
designs")."""

from __future__ import annotations

import json

import pytest

from bridge.tools.compare import compare
from bridge.wire.scenario import load
from plant_server.vehicles.rocket import ROLL_METRICS as METRICS

from sitl_helpers import arc_sitl

STUDIES = {name: [r.label for r in load(name).study] for name in ("ksp", "vanguard")}


@pytest.fixture(scope="module")
def ksp(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare-ksp")
    return compare("ksp", out), out


def test_p_leaves_a_steady_state_roll_rate(ksp):
    r, _ = ksp
    assert r["p-ksp"]["steady_state_error_rad_s"] > 0.01
    assert r["p-ksp"]["steady_state_error_rad_s"] > 10 * r["pi-ksp"]["steady_state_error_rad_s"]


def test_pi_drives_the_roll_rate_to_zero_without_oscillation(ksp):
    r, _ = ksp
    pi = r["pi-ksp"]
    assert pi["steady_state_error_rad_s"] < 0.002
    assert pi["saturated_fraction"] == 0.0
    assert pi["chatter"] < 25.0  # deg/s of fin travel: calm
    assert pi["peak_abs_fin_deg"] < 5.0


def test_pd_makes_the_fins_chatter(ksp):
    r, _ = ksp
    assert r["pd-ksp"]["chatter"] > 20 * r["pi-ksp"]["chatter"]
    assert r["pd-ksp"]["peak_abs_fin_deg"] == pytest.approx(10.0)


def test_pid_as_the_thesis_coded_it_behaves_like_pi_but_saturates_the_fins(ksp):
    r, _ = ksp
    thesis = r["pid-ksp-thesis"]
    assert thesis["steady_state_error_rad_s"] < 0.01  # the integral still does its work
    assert thesis["saturated_fraction"] > 0.05
    assert thesis["peak_abs_fin_deg"] == pytest.approx(10.0)
    assert thesis["chatter"] > 20 * r["pi-ksp"]["chatter"]


def test_pid_with_its_derivative_filtered_correctly_is_as_calm_as_pi(ksp):
    r, _ = ksp
    pid, pi = r["pid-ksp"], r["pi-ksp"]
    assert pid["saturated_fraction"] == 0.0
    assert pid["chatter"] < 2 * pi["chatter"]
    assert pid["steady_state_error_rad_s"] < 0.002


def test_compare_writes_its_json_and_png(ksp):
    r, out = ksp
    saved = json.loads((out / "compare.json").read_text())
    assert saved == r
    assert set(saved) == set(STUDIES["ksp"])
    assert all(set(v) == set(METRICS) for v in saved.values())
    assert (out / "compare.png").read_bytes()[:4] == b"\x89PNG"


def test_compare_command_prints_one_object_keyed_by_preset(tmp_path):
    proc = arc_sitl("compare", "--scenario", "vanguard", "--json", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert list(r) == list(STUDIES["vanguard"])
    for v in r.values():
        assert set(v) == set(METRICS)
    fixed = [r[n] for n in ("pi-vanguard", "pi-vanguard-slow", "pi-vanguard-strong")]
    chosen, slow, strong = (r[n] for n in ("pi-vanguard-scheduled",
                                           "pi-vanguard-slow-scheduled",
                                           "pi-vanguard-strong-scheduled"))
    # On a plant that matches the thesis's table 4.2, every one of its fixed-gain Vanguard PI
    # designs limit-cycles between the fin stops at high dynamic pressure (docs/thesis-study.md,
    # "The Vanguard designs"); all settle once qbar falls.
    assert all(v["saturated_fraction"] > 0.3 for v in fixed)
    assert all(v["peak_abs_roll_rate_rad_s"] > 2.0 for v in fixed)
    assert all(v["final_abs_roll_rate_rad_s"] < 0.01 for v in r.values())
    # The same three requests, scheduled over qbar, never saturate, and the thesis's findings
    # show: the chosen design is the calmest and settles by about 10 s ...
    for v in (chosen, slow, strong):
        assert v["saturated_fraction"] == 0.0
    assert chosen["rms_roll_rate_rad_s"] < fixed[0]["rms_roll_rate_rad_s"] / 5
    assert chosen["settling_time_s"] < 12.0
    assert chosen["rms_roll_rate_rad_s"] < 0.7 * min(slow["rms_roll_rate_rad_s"],
                                                     strong["rms_roll_rate_rad_s"])
    # ... the slow one is underpowered: the disturbance takes the roll rate twice as far ...
    assert slow["peak_abs_roll_rate_rad_s"] > 1.5 * chosen["peak_abs_roll_rate_rad_s"]
    assert slow["reverse_overshoot_pct"] < 100.0
    # ... and the strong integral overshoots the other way, by more than the first excursion
    assert strong["reverse_overshoot_pct"] > 140.0
    assert strong["reverse_overshoot_pct"] > chosen["reverse_overshoot_pct"] + 25.0


def test_unknown_study_is_named():
    proc = arc_sitl("compare", "--scenario", "saturn")
    assert proc.returncode == 1
    assert "compare --scenario saturn: unknown scenario 'saturn'" in proc.stderr
