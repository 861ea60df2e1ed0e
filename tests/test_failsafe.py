"""Failsafes of the flight software in lockstep flights, with the plant's fault injection:
fins neutral within one period, a STATUSTEXT saying why, and a clean return to control."""

from __future__ import annotations

import json

import pytest

from bridge.tools.launcher import RunOptions, run
from bridge.wire import contract as c
from bridge.wire.ingress import Decoder

from sitl_helpers import arc_sitl, fin_commands, free_port_pair, read_messages

pytestmark = pytest.mark.integration

FAULTS = ("gyro:nan@5+0.5", "imu:drop@8+0.5", "gyro:noise@11+0.1=5000")
PERIOD = 10_000_000


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("failsafe")
    args = ["run", "--out", str(out), "--no-plot", "--port", str(free_port_pair())]
    for f in FAULTS:
        args += ["--fault", f]
    proc = arc_sitl(*args)
    assert proc.returncode == 0, proc.stderr
    msgs = read_messages(out / "flight.mcap")
    control = sorted((json.loads(d) for _, d in msgs[c.KEY_FSW_CONTROL]), key=lambda r: r["seq"])
    texts = []
    decoder = Decoder()
    for t, raw in msgs[c.KEY_FSW_MAVLINK]:
        for m in decoder.feed(raw):
            if m.get_type() == "STATUSTEXT":
                texts.append((t, m.severity, m.text))
    return out, control, texts, proc


def _at(control, t_ns):
    return next(r for r in control if r["t_ns"] == t_ns)


def _neutral_between(control, a_ns, b_ns):
    return [r for r in control if a_ns <= r["t_ns"] < b_ns]


def test_non_finite_gyro_sets_the_fins_neutral_in_the_same_period(flight):
    _, control, texts, _ = flight
    t0 = 5_000_000_000
    assert _at(control, t0 - PERIOD)["failsafe"] == ""
    during = _neutral_between(control, t0, t0 + 500_000_000)
    assert len(during) == 50
    assert all(r["output_rad"] == 0.0 and r["failsafe"] == "gyro not finite" for r in during)
    assert (t0, 2, "FAILSAFE gyro not finite: fins neutral") in texts  # 2: CRITICAL


def test_lost_samples_set_the_fins_neutral_after_the_configured_periods(flight):
    _, control, texts, _ = flight
    t0 = 8_000_000_000
    held = _neutral_between(control, t0, t0 + 2 * PERIOD)
    assert all(r["failsafe"] == "" and r["sample_seq"] == -1 for r in held)  # holding
    assert held[0]["output_rad"] == _at(control, t0 - PERIOD)["output_rad"]
    neutral = _neutral_between(control, t0 + 2 * PERIOD, t0 + 500_000_000)
    assert len(neutral) == 48
    assert all(r["output_rad"] == 0.0 and r["failsafe"] == "no gyro for 3 periods"
               for r in neutral)
    assert (t0 + 2 * PERIOD, 2, "FAILSAFE no gyro for 3 periods: fins neutral") in texts


def test_out_of_range_gyro_sets_the_fins_neutral(flight):
    _, control, texts, _ = flight
    t0 = 11_000_000_000
    during = _neutral_between(control, t0, t0 + 100_000_000)
    flagged = [r for r in during if "over range" in r["failsafe"]]
    assert flagged and all(r["output_rad"] == 0.0 for r in flagged)
    assert any(text == "FAILSAFE gyro +35 rad/s over range: fins neutral" for _, _, text in texts)


def test_control_resumes_without_an_integrator_kick(flight):
    _, control, texts, _ = flight
    for start, end in ((5_000_000_000, 5_500_000_000), (8_000_000_000, 8_500_000_000)):
        before = _at(control, start - PERIOD)
        back = _at(control, end)
        assert back["failsafe"] == ""
        # the integrator carried over: at most one nominal step of the new error moved it
        assert abs(back["i"] - before["i"]) <= abs(1.877 * back["error_rad_s"] * 0.01) + 1e-12
        assert back["d"] == 0.0
        assert (end, 6, "FAILSAFE cleared: control resumed") in texts  # 6: INFO


def test_failsafes_are_counted_and_the_roll_is_recovered(flight):
    out, control, _, proc = flight
    s = json.loads((out / "summary.json").read_text())
    assert s["final_abs_roll_rate_rad_s"] < 0.05
    assert s["drops"]["flightsw.dropped_lost_samples"] == 50
    assert "FAILSAFE gyro not finite" in (out / "flightsw.log").read_text()


def test_in_process_flight_takes_the_same_failsafe_decisions(flight, tmp_path):
    out, _, _, _ = flight
    run(RunOptions(in_process=True, plot=False, out=tmp_path, faults=list(FAULTS)))
    assert fin_commands(tmp_path / "flight.mcap") == fin_commands(out / "flight.mcap")
