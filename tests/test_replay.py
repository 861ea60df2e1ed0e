"""Replay of recorded flights: re-flying the flight software bit for bit, catching a change,
republishing over Zenoh, surviving a killed recorder, and exporting for MATLAB."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest

from bridge import logs
from bridge.recorder import Recorder
from bridge.tools.bench import pids_with
from bridge.tools.summary import summarize
from bridge.wire import contract as c
from bridge.wire.zenoh_link import Node, tcp
from plant_server.vehicles.rocket import ImuSample

from sitl_helpers import (
    ROOT,
    arc_sitl,
    fin_commands,
    free_port_pair,
    recv_within,
    start_flight,
)

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("recorded")
    proc = arc_sitl("run", "--out", str(out), "--no-plot", "--port", str(free_port_pair()),
                    "--fault", "imu:drop@6+0.1")
    assert proc.returncode == 0, proc.stderr
    return out / "flight.mcap"


def test_unchanged_code_reproduces_every_command_exactly(flight):
    proc = arc_sitl("replay", str(flight), "--verify")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "identical: 2025 control steps" in proc.stdout


def test_a_changed_gain_is_caught_at_the_first_step_it_matters(flight):
    proc = arc_sitl("replay", str(flight), "--verify", "--gain", "kp=3.0")
    assert proc.returncode == 1
    # step 0 has zero error, so both give 0; the first sample with a roll rate differs
    assert "first divergence at step 1 (t = 0.010 s, sample 1)" in proc.stdout
    assert "largest difference" in proc.stdout


def test_another_controller_writes_a_new_log_of_the_reflown_commands(flight, tmp_path):
    out = tmp_path / "slow.mcap"
    proc = arc_sitl("replay", str(flight), "--controller", "pi-vanguard-slow", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    new = fin_commands(out)
    old = fin_commands(flight)
    assert len(new) == len(old) and new != old
    log = logs.read(out)
    assert log.complete and log.metadata["run"]["controller"] == "pi-vanguard-slow"
    # and the new log itself replays exactly with the controller it names
    assert arc_sitl("replay", str(out), "--verify").returncode == 0


def test_a_log_reflown_with_other_gains_replays_exactly_itself(flight, tmp_path):
    out = tmp_path / "kp.mcap"
    assert arc_sitl("replay", str(flight), "--gain", "kp=3.5", "--out", str(out)).returncode == 0
    proc = arc_sitl("replay", str(out), "--verify")
    assert proc.returncode == 0, proc.stdout
    assert logs.read(out).metadata["run"]["gains"] == "kp=3.5"


def test_a_step_missing_from_the_log_is_reported_as_missing_not_as_a_change(flight):
    from bridge import replay

    rec = replay.read_flight(flight)
    reflown = replay.refly(rec)
    rec.control = rec.control[:100] + rec.control[101:]  # as a dropping publisher would lose it
    result = replay.verify(rec, reflown)
    assert result.first is None and result.compared == result.steps - 1
    assert not result.identical
    assert "1 of 2025 steps have no recorded command" in replay.report(result)


def test_a_log_that_lost_a_step_replays_up_to_it_and_says_so(flight):
    """A real-time log that lost a step's record lost its input too: the re-fly, which
    follows the log, cannot follow the integrator past it. Verify names the loss, agrees with
    every step before it, and does not call the flight identical."""
    from bridge import replay

    rec = replay.read_flight(flight)
    rec.control = rec.control[:100] + rec.control[101:]
    result = replay.verify(rec, replay.refly(rec))
    assert (result.lost, result.first_lost) == (1, 100)
    assert not result.identical and result.agrees_up_to_the_loss
    assert result.first is not None and result.first.recorded_step > 100  # the PI's state
    text = replay.report(result)
    assert "1 control steps lost from the log, the first at recorded step 100" in text
    assert "every step before it agrees" in text
    # a divergence before the loss is the code's, not the log's
    early = replay.verify(rec, [msgspec.structs.replace(i, output_rad=i.output_rad + 1e-9)
                                if k == 50 else i
                                for k, i in enumerate(replay.refly(rec))])
    assert not early.agrees_up_to_the_loss and early.first.recorded_step == 50
    assert "before any lost step" in replay.report(early)


def test_publish_drives_a_separate_flight_software_process_to_the_same_commands(flight):
    port = free_port_pair()
    fsw = subprocess.Popen([sys.executable, "-m", "flightsw.node", "--listen", tcp(port)],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        with Node("listener", connect=[tcp(port)]) as node:
            control = node.inbox(c.KEY_FSW_CONTROL, capacity=1 << 14)
            node.announce()
            node.wait_for([c.NODE_FSW], 30)
            proc = arc_sitl("replay", str(flight), "--publish", "--speed", "0", "--connect",
                            tcp(port), "--only", "arc/plant", "--wait-for", c.NODE_FSW)
            assert proc.returncode == 0, proc.stderr
            fsw.wait(timeout=30)
            got = []
            while (m := control.try_recv()) is not None:
                d = json.loads(m.payload.to_bytes())
                got.append((d["t_ns"], d["output_rad"]))
    finally:
        if fsw.poll() is None:
            fsw.kill()
    assert fsw.returncode == 0
    assert got == fin_commands(flight)


def _paced_arrivals(tmp_path: Path, seconds: float, speed: str) -> list[float]:
    """Wall-clock arrival times, at a subscriber of ours, of ``seconds`` of 100 Hz IMU
    samples that ``arc-sitl replay --publish --speed`` puts back on Zenoh."""
    log = tmp_path / f"imu-{speed}.mcap"
    rec = Recorder(log)
    n = round(seconds * 100)
    for k in range(n):
        s = ImuSample(seq=k, t_ns=k * 10_000_000, gyro=(0.0, 0.0, 0.0),
                        accel=(0.0, 0.0, 0.0), baro_alt_m=0.0)
        rec.write_contract(c.KEY_IMU, s.t_ns, s.encode())
    rec.close()
    port = free_port_pair()
    with Node("pace-listener", listen=[tcp(port)]) as node:
        inbox = node.inbox(c.KEY_IMU, capacity=1 << 14)
        node.announce()  # the replay starts once it sees us: nothing is missed
        proc = subprocess.Popen([sys.executable, "-m", "bridge.tools.cli", "replay", str(log),
                                 "--publish", "--speed", speed, "--connect", tcp(port),
                                 "--wait-for", "pace-listener"], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            arrivals = []
            for _ in range(n):
                recv_within(inbox, what="replayed sample")
                arrivals.append(time.perf_counter())
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, err
    assert f"published {n} messages" in out
    return arrivals


@pytest.mark.parametrize(("seconds", "speed"), [(2.0, "1"), (20.0, "10")])
def test_publish_keeps_the_recorded_pace(tmp_path, seconds, speed):
    """2 s of samples at --speed 1, and 20 s at --speed 10, both take 2 s from the first
    sample to the last: no sample is published before its time. The limits leave a loaded
    machine a second of slack either way; unpaced, the samples arrive within milliseconds,
    and at the wrong speed in 0.2 s or 20 s."""
    arrivals = _paced_arrivals(tmp_path, seconds, speed)
    span = arrivals[-1] - arrivals[0]
    expected = (seconds - 0.01) / float(speed)
    assert expected - 1.0 < span < expected + 5.0


def _wait_for_log_time(path: Path, seconds: float, timeout_s: float = 60.0) -> None:
    """Until the log being written holds ``seconds`` of flight, read as a crash would leave
    it (up to its last complete chunk), while the recorder is still recording."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            log = logs.read(path)
        except logs.LogError:  # not there yet, or nothing written out yet
            log = None
        if log is not None:
            # a recorder that closed its log has stopped (its peers gone silent for Zenoh's
            # lease): what it held then came from closing, not from its flushes
            assert not log.complete, f"{path} was closed before it held {seconds} s"
            if log.messages and max(t for _, t, _ in log.messages) >= seconds * 1e9:
                return
        time.sleep(0.05)
    raise AssertionError(f"{path} never held {seconds} s of flight")


def test_a_killed_recorder_leaves_a_log_that_reads_and_replays(tmp_path):
    """The recorder writes its open chunk out every 0.25 s of flight. The plant and the flight
    software are frozen (SIGSTOP) once the flight has lasted 2 s; whatever the recorder then
    still has to take in, the file must come to hold all but the last 0.25 s of it, which
    needs the flushes (a whole chunk is seconds of flight). Then the recorder is killed: all
    of that stays, and reads and replays. (How much the plant flies beyond the log in a real
    crash depends on how far the recorder lagged: the machine's, measured by 'arc-sitl bench
    --crash'.)"""
    port = free_port_pair()
    out = tmp_path / "crash"
    launcher = start_flight(port, out)
    frozen: list[int] = []
    try:
        try:
            with Node("observer", connect=[tcp(port)]) as node:
                imu = node.inbox(c.KEY_IMU)
                seen_ns = 0
                while seen_ns < 2_000_000_000:
                    msg = recv_within(imu, what="IMU sample")
                    seen_ns = max(seen_ns, ImuSample.decode(msg.payload.to_bytes()).t_ns)
                frozen = (pids_with("plant_server.node", f"127.0.0.1:{port}")
                          + pids_with("flightsw.node", f"127.0.0.1:{port + 1}"))
                for p in frozen:  # nothing new for the recorder; the plant has flown seen_ns
                    os.kill(p, signal.SIGSTOP)
            _wait_for_log_time(out / "flight.mcap", seen_ns * 1e-9 - 0.26)
            (pid,) = pids_with("bridge.node", tcp(port + 1))
            os.kill(pid, signal.SIGKILL)
        finally:
            for p in frozen:
                try:
                    os.kill(p, signal.SIGCONT)
                except ProcessLookupError:
                    pass
        _, err = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert "arc-bridge exited with code -9" in err
    mcap = out / "flight.mcap"
    info = json.loads(arc_sitl("info", str(mcap), "--json").stdout)
    assert info["truncated"] and info["messages"] > 100
    text = arc_sitl("info", str(mcap)).stdout
    assert "TRUNCATED" in text and "recovered" in text
    assert info["end_s"] >= seen_ns * 1e-9 - 0.26  # what was written out is all there
    replay = arc_sitl("replay", str(mcap), "--verify")
    assert replay.returncode == 0 and "identical" in replay.stdout


def test_mat_export_loads_back_with_the_same_samples(flight, tmp_path):
    from scipy.io import loadmat

    mat = tmp_path / "flight.mat"
    proc = arc_sitl("export", str(flight), "--mat", str(mat), "--csv", str(tmp_path / "csv"))
    assert proc.returncode == 0, proc.stderr
    m = loadmat(mat, simplify_cells=True)
    imu = m["imu"]
    names = list(imu["Names"])
    rows = [json.loads(d) for _, _, d in logs.read(flight).by_topic(c.KEY_IMU)]
    assert imu["Data"].shape == (len(rows), len(names))
    assert np.array_equal(imu["Time"].ravel(), [r["t_ns"] * 1e-9 for r in rows])
    gx = imu["Data"][:, names.index("gyro_x")]
    assert np.array_equal(gx, [r["gyro"][0] for r in rows])
    assert (tmp_path / "csv" / "truth.csv").read_text().startswith("t_s,seq,t_ns,altitude_m")


def test_logs_from_elsewhere_get_a_clear_error(tmp_path):
    other = tmp_path / "other.mcap"
    rec = Recorder(other)
    rec.write("some/other/topic", 0, b"{}")
    rec.close()
    proc = arc_sitl("replay", str(other), "--verify")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "no scenario attachment" in proc.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all" * 10)
    proc = arc_sitl("info", str(junk))
    assert proc.returncode == 2 and "not an MCAP log" in proc.stderr


def test_a_fin_step_at_a_time_replays_bit_for_bit(tmp_path):
    """``--fin-deg 10 --step-at 2.5`` over three processes: neutral before 2.5 s, 10 deg from
    it, and the log's ``step_at_s`` lets replay re-fly exactly that (without it, every step
    before 2.5 s would differ)."""
    proc = arc_sitl("run", "--scenario", "ksp", "--controller", "open-loop", "--fin-deg", "10",
                    "--step-at", "2.5", "--max-time", "6", "--out", str(tmp_path), "--no-plot",
                    "--port", str(free_port_pair()))
    assert proc.returncode == 0, proc.stderr
    log = tmp_path / "flight.mcap"
    assert logs.read(log).metadata["run"]["step_at_s"] == "2.5"
    fins = fin_commands(log)
    assert {f for t, f in fins if t < 2_500_000_000} == {0.0}
    assert {f for t, f in fins if t >= 2_500_000_000} == {np.float32(np.radians(10.0))}
    proc = arc_sitl("replay", str(log), "--verify")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "identical: 600 control steps" in proc.stdout


def test_a_log_recorded_before_vehicles_were_plug_ins_replays_bit_for_bit():
    """tests/data/vanguard-before-plugins.mcap was recorded by the stack before its layout
    changed (no ``plant`` in its scenario, the contract's old module): replay reads its
    scenario as the rocket's and re-flies every command exactly."""
    log = ROOT / "tests" / "data" / "vanguard-before-plugins.mcap"
    proc = arc_sitl("replay", str(log), "--verify")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip() == "identical: 150 control steps, every command bit for bit"
    s = summarize(log)
    assert s["vehicle"] == "rocket" and s["control_steps"] == 150


def test_info_lists_schemas_the_time_span_and_the_sequence_gaps(flight):
    """README: 'arc-sitl info' gives channels with schemas and counts, the time span, and the
    sequence gaps per stream. The recorded flight lost 0.1 s of IMU samples to a fault."""
    proc = arc_sitl("info", str(flight), "--json")
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    log = logs.read(flight)
    times = [t for _, t, _ in log.messages]
    assert (r["start_s"], r["end_s"]) == (0.0, max(times) * 1e-9) and r["end_s"] > 20.0
    by_topic = {ch["topic"]: ch for ch in r["channels"]}
    assert set(by_topic) == set(log.topic_counts())
    contract = c.topics(logs.flight_scenario(log)).json
    for topic, ch in by_topic.items():
        assert ch["messages"] == log.topic_counts()[topic]
        if topic in contract:  # the contract's own schema, by name
            assert ch["encoding"] == "json" and ch["schema_encoding"] == "jsonschema"
            assert ch["schema"] == f"arc.{contract[topic].__name__}"
    raw = by_topic[c.KEY_FSW_MAVLINK]
    assert (raw["encoding"], raw["schema_encoding"]) == ("mavlink2", "")  # raw frames
    assert r["sequence_gaps"] == {c.KEY_IMU: 10}  # imu:drop@6+0.1 at 100 Hz, nothing else
    text = arc_sitl("info", str(flight)).stdout
    assert f"time span:   0.000 s to {r['end_s']:.3f} s" in text
    assert f"sequence gaps: {c.KEY_IMU}: 10" in text
    assert "arc.ImuSample [jsonschema]" in text
