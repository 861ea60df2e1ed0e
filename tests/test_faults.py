"""Every injectable fault, in a lockstep flight: it appears in the recorded log at its time,
and its effect shows in the recorded data."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from bridge.tools.launcher import RunOptions, run
from bridge.wire import contract as c
from bridge.wire.scenario import ScenarioError, parse_fault

from sitl_helpers import arc_sitl, free_port_pair, scenario_copy

T0, T1 = 5.0, 6.0  # every fault here runs from 5 s to 6 s


def _fly(tmp_path, *faults: str, **kw) -> dict[str, list[tuple[int, dict]]]:
    summary, out = run(RunOptions(in_process=True, plot=False, out=tmp_path, faults=list(faults),
                                  **kw))
    topics: dict[str, list] = {}
    with open(out / "flight.mcap", "rb") as fh:
        for _s, ch, m in make_reader(fh).iter_messages():
            if ch.message_encoding == "json":
                topics.setdefault(ch.topic, []).append((m.log_time, json.loads(m.data)))
    topics["summary"] = [(0, summary)]
    return topics


def _during(rows, a=T0, b=T1):
    return [d for t, d in rows if a * 1e9 <= t < b * 1e9]


def _events(log):
    return [(d["target"], d["kind"], d["phase"], t) for t, d in log[c.KEY_FAULT]]


def _check_logged(log, label):
    target, kind = label.split(":")
    assert _events(log) == [(target, kind, "start", int(T0 * 1e9)),
                            (target, kind, "end", int(T1 * 1e9))]
    faults = log["summary"][0][1]["faults"]
    assert [f["phase"] for f in faults] == ["start", "end"]
    assert faults[0]["t_s"] == pytest.approx(T0)


def test_gyro_off_reads_zero(tmp_path):
    log = _fly(tmp_path, "gyro:off@5+1")
    _check_logged(log, "gyro:off")
    during = _during(log[c.KEY_IMU])
    assert len(during) == 100 and all(d["gyro"] == [0.0, 0.0, 0.0] for d in during)
    assert _during(log[c.KEY_IMU], T1, T1 + 0.1)[0]["gyro"] != [0.0, 0.0, 0.0]


def test_gyro_stuck_holds_its_last_reading(tmp_path):
    log = _fly(tmp_path, "gyro:stuck@5+1")
    _check_logged(log, "gyro:stuck")
    during = _during(log[c.KEY_IMU])
    assert len({tuple(d["gyro"]) for d in during}) == 1
    before = _during(log[c.KEY_IMU], T0 - 0.01, T0)[0]
    assert during[0]["gyro"] == before["gyro"]


def test_gyro_noise_burst_raises_the_noise(tmp_path):
    log = _fly(tmp_path, "gyro:noise@5+1=20")
    _check_logged(log, "gyro:noise")
    imu = {t: d for t, d in log[c.KEY_IMU]}
    truth = {t: d for t, d in log[c.KEY_TRUTH]}
    def err(a, b):
        return np.array([imu[t]["gyro"][0] - math.degrees(truth[t]["roll_rate_rad_s"])
                         for t in imu if a * 1e9 <= t < b * 1e9])
    assert err(T0, T1).std() > 10 * err(T1 + 1, T1 + 2).std()
    assert err(T0, T1).std() == pytest.approx(20, rel=0.2)


def test_gyro_nan_travels_as_null_and_never_reaches_the_fins(tmp_path):
    log = _fly(tmp_path, "gyro:nan@5+1")
    _check_logged(log, "gyro:nan")
    assert all(d["gyro"] == [None, None, None] for d in _during(log[c.KEY_IMU]))
    control = _during(log[c.KEY_FSW_CONTROL])
    assert len(control) == 100 and all(d["output_rad"] == 0.0 for d in control)
    assert log["summary"][0][1]["final_abs_roll_rate_rad_s"] < 0.05


def test_gyro_delay_repeats_old_readings(tmp_path):
    log = _fly(tmp_path, "gyro:delay@5+1=0.05")
    _check_logged(log, "gyro:delay")
    gyro = {t: d["gyro"] for t, d in log[c.KEY_IMU]}
    step = 10_000_000
    t0 = int(T0 * 1e9)
    assert gyro[t0] == gyro[t0 - 5 * step]  # 50 ms late: the reading of five samples ago


def test_imu_drop_loses_the_messages_and_the_gap_is_seen(tmp_path):
    log = _fly(tmp_path, "imu:drop@5+1")
    _check_logged(log, "imu:drop")
    assert _during(log[c.KEY_IMU]) == []
    seqs = [d["seq"] for _, d in log[c.KEY_IMU]]
    assert max(b - a for a, b in zip(seqs, seqs[1:], strict=False)) == 101  # 100 lost


# The servo faults need a fin command that moves: the thesis's fixed gains, which bang the
# fins between their stops at high dynamic pressure, give one.
BANGING = {"controller": "pi-vanguard"}


def test_servo_jam_holds_the_fin_whatever_the_command(tmp_path):
    log = _fly(tmp_path, "servo:jam@5+1", **BANGING)
    _check_logged(log, "servo:jam")
    truth = _during(log[c.KEY_TRUTH], T0 + 0.01, T1)
    (jammed_at,) = {d["fin_pos_rad"] for d in truth}
    assert all(abs(d["fin_cmd_rad"] - jammed_at) > 0.01 for d in truth[10:])  # not following
    after = _during(log[c.KEY_TRUTH], T1 + 0.1, T1 + 0.5)
    assert len({d["fin_pos_rad"] for d in after}) > 5  # free again


def test_slow_servo_moves_at_a_fraction_of_its_speed(tmp_path):
    log = _fly(tmp_path, "servo:slow@5+1=0.1", **BANGING)
    _check_logged(log, "servo:slow")
    pos = [d["fin_pos_rad"] for d in _during(log[c.KEY_TRUTH], T0 + 0.01, T1)]
    steps = np.abs(np.diff(pos))
    assert steps.max() <= math.radians(0.1 * 270 * 0.01) + 1e-9
    pos_after = [d["fin_pos_rad"] for d in _during(log[c.KEY_TRUTH], T1 + 0.01, T1 + 2)]
    assert np.abs(np.diff(pos_after)).max() > 2 * steps.max()


def test_faults_can_come_from_the_scenario_file(tmp_path):
    sc = scenario_copy(tmp_path, lambda t: t + '\n[[faults]]\ntarget = "gyro"\nkind = "off"\n'
                       'start_s = 5.0\nduration_s = 1.0\n', name="faulty.toml")
    log = _fly(tmp_path / "out", scenario=str(sc))
    _check_logged(log, "gyro:off")


@pytest.mark.parametrize(("spec", "why"), [
    ("servo:slow@1", "servo:slow needs a speed factor"),
    ("servo:slow@1=1.5", "servo:slow needs a speed factor"),
    ("gyro:noise@1+1", "gyro:noise needs a sigma"),
    ("gyro:delay@1=-0.01", "gyro:delay needs a delay"),
    ("gyro:delay@1=0.015", "whole number of IMU periods"),
])
def test_fault_values_that_would_do_something_else_are_refused(spec, why):
    from bridge.wire.scenario import load, with_overrides

    with pytest.raises(ScenarioError, match=why):
        with_overrides(load("vanguard"), faults=(parse_fault(spec),))


@pytest.mark.integration
def test_lost_samples_are_all_counted_when_the_imu_is_faster_than_the_loop(tmp_path):
    proc = arc_sitl("run", "--out", str(tmp_path), "--no-plot", "--port", str(free_port_pair()),
                    "--imu-rate", "1000", "--max-time", "3", "--fault", "imu:drop@2+0.2")
    assert proc.returncode == 0, proc.stderr
    drops = json.loads((tmp_path / "summary.json").read_text())["drops"]
    assert drops["flightsw.dropped_lost_samples"] == 200  # 0.2 s of 1 kHz samples
    assert drops["arc-bridge.dropped_seq_gaps"] == 200


def test_bad_fault_specs_are_named():
    with pytest.raises(ScenarioError, match="unknown fault"):
        parse_fault("gyro:explode@3")
    with pytest.raises(ScenarioError, match="TARGET:KIND@START"):
        parse_fault("gyro:off")
    assert parse_fault("servo:slow@8+2=0.25").value == 0.25


@pytest.mark.integration
def test_faults_in_a_three_process_flight_are_logged_at_their_time(tmp_path):
    proc = arc_sitl("run", "--out", str(tmp_path), "--no-plot", "--port",
                    str(free_port_pair()), "--fault", "gyro:stuck@5+1", "--fault",
                    "servo:jam@8+0.5", "--fault", "imu:drop@10+0.2")
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "flight.mcap", "rb") as fh:
        events = [(json.loads(m.data)["kind"], json.loads(m.data)["phase"], m.log_time)
                  for _s, _c, m in make_reader(fh).iter_messages(topics=[c.KEY_FAULT])]
    assert sorted(events, key=lambda e: e[2]) == [
        ("stuck", "start", 5_000_000_000), ("stuck", "end", 6_000_000_000),
        ("jam", "start", 8_000_000_000), ("jam", "end", 8_500_000_000),
        ("drop", "start", 10_000_000_000), ("drop", "end", 10_200_000_000)]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["drops"]["flightsw.dropped_lost_samples"] == 20  # 0.2 s of 100 Hz samples
