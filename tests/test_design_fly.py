"""``arc-sitl design pi --from-log`` and ``--fly``: identify, design, and fly the design as a
reference step in a real three-process lockstep run, measured from its log.

Tolerances (docs/thesis-study.md, "Flying the design"): the flown overshoot within 2
percentage points and the flown 2 % settling time within 0.3 s of the continuous closed loop on
the flown plant. On a first-order plant that is the design's own prediction; on the KSP plant,
whose 0.4 s lag the first-order design leaves out, it is the prediction on the scenario's
transfer function.
"""

from __future__ import annotations

import json
import math
import tomllib

import pytest

from bridge.tools import design_fly as verify
from bridge.tools.cli import main
from bridge.wire import scenario as scn

from sitl_helpers import arc_sitl, scenario_copy

OS_TOL_PCT = 2.0  # percentage points
TS_TOL_S = 0.3


def _no_disturbance(text: str) -> str:
    return text.replace("disturbance_deg = 1.5", "disturbance_deg = 0.0")


def _first_order(text: str) -> str:
    return _no_disturbance(text).replace("den = [0.9, 2.65, 1.0]", "den = [2.25, 1.0]")


@pytest.fixture(scope="module")
def open_loop_log(tmp_path_factory):
    """An open-loop 10 deg step of the KSP rocket, flown by `arc-sitl run` (three processes).
    The fin is held from t = 0, where A and the stabiliser offset cannot be told apart, so
    the offset is zero here and the fit is told so (--no-offset)."""
    tmp = tmp_path_factory.mktemp("openloop")
    sc = scenario_copy(tmp, _no_disturbance, builtin="ksp", name="ksp-still.toml")
    proc = arc_sitl("run", "--scenario", str(sc), "--controller", "open-loop", "--fin-deg", "10",
                    "--max-time", "12", "--no-plot", "--out", str(tmp / "run"))
    assert proc.returncode == 0, proc.stderr
    return tmp / "run" / "flight.mcap"


@pytest.mark.integration
def test_from_log_designs_on_the_identified_plant_and_flies_it(open_loop_log, tmp_path):
    proc = arc_sitl("design", "pi", "--from-log", str(open_loop_log), "--lag", "--no-offset",
                    "--overshoot", "10", "--settling", "4", "--fly", "--no-plot",
                    "--out", str(tmp_path / "fly"), "--json")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    m = d["identified"]
    # the fit, in the unit the KSP presets command (10 deg), with its sign
    assert m["unit_deg"] == 10.0 and m["gain"] == pytest.approx(-2.4, rel=0.01)
    assert m["tau_s"] == pytest.approx(2.25, rel=0.03) and m["lag_s"] == pytest.approx(0.4, rel=0.1)
    assert d["gain"] == pytest.approx(abs(m["gain"])) and d["tau_s"] == m["tau_s"]

    # the same gains as the design given the identified values by hand
    by_hand = arc_sitl("design", "pi", "--gain", repr(abs(m["gain"])), "--tau", repr(m["tau_s"]),
                       "--overshoot", "10", "--settling", "4", "--json")
    assert by_hand.returncode == 0, by_hand.stderr
    h = json.loads(by_hand.stdout)
    assert (d["kp"], d["ki"]) == pytest.approx((h["kp"], h["ki"]), rel=1e-12)

    # the lag the first-order design leaves out is named, and what it does
    lagged = d["with_identified_lag"]
    assert lagged["stable"] and lagged["overshoot_pct"] > d["achieved_overshoot_pct"] + 20
    assert any("lag" in n and "overshoot" in n for n in d["notes"])

    # flown on the log's own scenario: the loop is stable (sign right), the fins never
    # saturated, and the flight does what the lagged plant predicts, not the design model
    f = d["flight"]
    assert f["saturated_steps"] == 0 and f["peak_fin_deg"] < f["fin_limit_deg"]
    assert f["final_rad_s"] == pytest.approx(f["reference_rad_s"], rel=0.02)
    assert (f["kp"], f["ki"]) == pytest.approx((d["kp"], d["ki"]))  # same unit: 10 deg
    plant = f["on_scenario_plant"]
    assert d["flown_overshoot_pct"] == pytest.approx(plant["overshoot_pct"], abs=OS_TOL_PCT)
    assert d["flown_settling_s"] == pytest.approx(plant["settling_s"], abs=TS_TOL_S)
    assert d["flown_overshoot_pct"] > d["achieved_overshoot_pct"] + 20
    flown = tomllib.loads((tmp_path / "fly" / "ksp-still-step.toml").read_text())
    assert flown["controller"]["kp"] == f["kp"] and flown["controller"]["ki"] == f["ki"]
    summary = json.loads((tmp_path / "fly" / "summary.json").read_text())
    assert set(summary["processes"]) == {"plant-server", "flightsw", "arc-bridge"}
    assert summary["mode"] == "lockstep"


@pytest.mark.integration
def test_flown_pi_meets_its_predicted_overshoot_and_settling(tmp_path):
    """On a first-order plant the design model is the plant: the flight (100 Hz PI, backward
    Euler, float32 commands) meets the design's own prediction."""
    sc = scenario_copy(tmp_path, _first_order, builtin="ksp", name="ksp-first.toml")
    proc = arc_sitl("design", "pi", "--gain", "2.4", "--tau", "2.25", "--overshoot", "10",
                    "--settling", "4", "--meeting", "--fly", "--scenario", str(sc),
                    "--no-plot", "--out", str(tmp_path / "fly"), "--json")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    assert d["flown_predicted_overshoot_pct"] == pytest.approx(10.0, abs=0.01)  # meeting gains
    assert d["flight"]["ki"] == pytest.approx(d["meeting_gains"]["ki"])
    assert d["flight"]["ki"] < d["ki"]
    assert d["flown_overshoot_pct"] == pytest.approx(10.0, abs=OS_TOL_PCT)
    assert d["flown_settling_s"] == pytest.approx(d["flown_predicted_settling_s"], abs=TS_TOL_S)
    assert d["flight"]["saturated_steps"] == 0 and not d["flown_saturated"]
    assert (tmp_path / "fly" / "flight.mcap").is_file() and d["flown_log"].endswith(
        "flight.mcap")


def test_argument_errors_are_clear(capsys, tmp_path):
    cases = [
        (["--gain", "2.4", "--from-log", "x.mcap"], "not allowed with argument"),
        (["--gain", "2.4"], "--gain needs --tau"),
        (["--from-log", "x.mcap", "--tau", "2"], "--tau goes with --gain"),
        (["--gain", "2.4", "--tau", "2", "--lag"], "go with --from-log"),
        (["--gain", "2.4", "--tau", "2", "--meeting"], "--meeting go with --fly"),
        (["--gain", "2.4", "--tau", "2", "--fly"], "needs --scenario"),
        (["--gain", "2.4", "--tau", "2", "--fly", "--scenario", "ksp", "--step", "-1"],
         "--step must be positive"),
        ([], "one of the arguments --gain --from-log is required"),
    ]
    for extra, why in cases:
        argv = ["design", "pi", "--overshoot", "10", "--settling", "4", *extra]
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
        err = capsys.readouterr().err
        assert code == 2 and why in err, (extra, err)
    assert main(["design", "pi", "--from-log", str(tmp_path / "none.mcap"), "--overshoot", "10",
                 "--settling", "4"]) == 2
    assert "none.mcap" in capsys.readouterr().err


def test_a_sign_that_makes_positive_feedback_is_refused(tmp_path):
    sc = scenario_copy(tmp_path, lambda t: t.replace("sign = -1", "sign = 1"), builtin="ksp")
    proc = arc_sitl("design", "pi", "--gain", "2.4", "--tau", "2.25", "--overshoot", "10",
                    "--settling", "4", "--fly", "--scenario", str(sc),
                    "--out", str(tmp_path / "fly"))
    assert proc.returncode == 2 and "positive feedback" in proc.stderr
    assert not (tmp_path / "fly" / "flight.mcap").exists()


# --- pure logic ------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["ksp", "vanguard"])
def test_scenario_files_survive_the_toml_writer(name):
    data = tomllib.loads(scn.load(name).source.read_text())
    assert tomllib.loads(scn.to_toml(data)) == data


def test_the_step_copy_takes_out_everything_but_the_step(tmp_path):
    src = scenario_copy(tmp_path, lambda t: t + '\n[[faults]]\ntarget = "gyro"\nkind = "off"\n'
                        'start_s = 1.0\n', builtin="vanguard")
    path = verify.write_step_scenario(scn.load(str(src)), tmp_path / "out", 2.5, 1.5, 0.3, 8.0)
    sc = scn.load(str(path))
    c = sc.controller
    assert (c.kp, c.ki, c.kd, c.tf, c.reference_rad_s) == (2.5, 1.5, 0.0, 0.0, 0.3)
    assert c.preset == "pi-vanguard-scheduled" and c.sign == -1
    # its own Kp and Ki fly, not the preset's schedule
    from flightsw.core import make_config

    cfg = make_config(sc)
    assert cfg.schedule is None and (cfg.gains.kp, cfg.gains.ki) == (2.5, 1.5)
    assert sc.roll.misalignment == 0.0 and sc.roll.initial_roll_rate_rad_s == 0.0
    assert sc.sensors.gyro.noise_std == 0.0 and sc.sensors.gyro.bias == 0.0
    assert sc.sensors.gyro.resolution == 0.061  # the sensor itself stays
    assert sc.servo.model == "ST3215" and sc.faults == ()
    assert sc.timing.max_time_s == 8.0 and sc.timing.until == "landing"
    assert sc.motor.thrust_curve.parent == (tmp_path / "out").resolve()


def test_units_and_sign_of_the_flown_loop():
    ksp = scn.load("ksp")
    assert verify.output_unit_deg(ksp) == pytest.approx(10.0)
    plant = verify.loop_plant(ksp)  # controller output [10 deg] -> roll rate, sign corrected
    import control

    assert float(control.dcgain(plant)) == pytest.approx(2.4)
    van = scn.load("vanguard")
    assert verify.output_unit_deg(van) == pytest.approx(math.degrees(1.0))
    assert verify.loop_plant(van) is None
    # a gain per 10 deg of fin, flown by a preset that commands radians
    kp, ki = verify.convert_gains(1.0, 2.0, 10.0, math.degrees(1.0))
    assert kp == pytest.approx(math.radians(10.0)) and ki == pytest.approx(2 * math.radians(10))
    verify.check_sign(ksp)
    verify.check_sign(ksp, identified_gain=-2.4)
    with pytest.raises(ValueError, match="positive feedback"):
        verify.check_sign(ksp, identified_gain=2.4)


def test_settling_time_is_the_last_entry_into_the_band():
    import numpy as np

    t = np.arange(6.0)
    assert verify.settling_time(t, np.array([0, 1.2, 0.97, 1.01, 1.0, 1.0]), 1.0) == 3.0
    assert verify.settling_time(t, np.array([0, 1, 1, 1, 1, 1.5]), 1.0) is None
