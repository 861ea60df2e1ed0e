"""Bad input ends a run with one clear line naming the cause, stops every process, and leaves
whatever was recorded as a readable MCAP file."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bridge.tools.bench import pids_with, wait_for_flight_time
from bridge.tools.summary import summarize
from bridge.wire import contract as c

from sitl_helpers import ROOT, arc_sitl, read_messages, scenario_copy, start_flight

pytestmark = pytest.mark.integration


def _scenario_copy(tmp_path: Path, edit) -> Path:
    return scenario_copy(tmp_path, edit, name="broken.toml")


def _one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


def test_malformed_scenario_names_the_field(tmp_path):
    bad = _scenario_copy(tmp_path, lambda t: t.replace("dry_mass_kg = 5.00", 'dry_mass_kg = "5"'))
    line = _one_line_error(arc_sitl("run", "--scenario", str(bad), "--out", str(tmp_path / "o")))
    assert "broken.toml" in line and "[vehicle] dry_mass_kg" in line and "number" in line


def test_incomplete_scenario_names_the_missing_field(tmp_path):
    bad = _scenario_copy(tmp_path, lambda t: t.replace("launch_rail_m = 5.0\n", ""))
    line = _one_line_error(arc_sitl("run", "--scenario", str(bad), "--out", str(tmp_path / "o")))
    assert "missing field 'launch_rail_m'" in line


def test_unknown_scenario_and_controller_are_named(tmp_path):
    line = _one_line_error(arc_sitl("run", "--scenario", "saturn-v"))
    assert "unknown scenario 'saturn-v'" in line and "vanguard" in line
    line = _one_line_error(arc_sitl("run", "--controller", "lqr", "--out", str(tmp_path)))
    assert "unknown controller 'lqr'" in line and "pi-vanguard" in line


def test_port_in_use_is_reported(tmp_path, port):
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        line = _one_line_error(arc_sitl("run", "--port", str(port), "--out", str(tmp_path)))
    assert f"port {port}" in line and "already in use" in line


def test_ports_a_flight_picks_itself_are_ones_the_kernel_never_hands_out():
    """Between the launcher's choice and a node's bind, the kernel may give an ephemeral port
    to any process's outgoing connection; the launcher chooses below that range, and skips a
    port in use."""
    from bridge.tools.launcher import ephemeral_low, free_ports

    top = ephemeral_low()
    picks = [free_ports(2) for _ in range(200)]
    assert all(b == a + 1 and top // 2 <= a and b < top for a, b in picks)
    assert len({a for a, _ in picks}) > 150  # spread, not one port every time
    import random

    (first,) = free_ports(1, random.Random(7))  # what this seed picks while it is free ...
    with socket.socket() as s:
        s.bind(("127.0.0.1", first))
        s.listen()
        (second,) = free_ports(1, random.Random(7))  # ... and while it is in use
    assert second != first


@pytest.mark.parametrize("node", ["plant_server.node", "flightsw.node", "bridge.node"])
def test_a_node_stopped_while_it_waits_for_its_peers_stops_at_once(tmp_path, port, node):
    """SIGTERM (the launcher stopping a flight that failed to start, Ctrl-C) reaches a node
    that waits for peers that will not come: it stops then, naming the signal, rather than at
    the end of its start-up time-out."""
    from bridge.wire.zenoh_link import tcp

    args = {"plant_server.node": ["--listen", tcp(port)],
            "flightsw.node": ["--listen", tcp(port)],
            "bridge.node": ["--listen", tcp(port), "--out", str(tmp_path / "flight.mcap")]}
    proc = subprocess.Popen([sys.executable, "-m", node, *args[node], "--wait-for", "nobody",
                             "--startup-timeout", "600"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while True:  # its session listens: main has blocked the signals, it is starting
            with socket.socket() as probe:
                if probe.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert time.monotonic() < deadline and proc.poll() is None, proc.stderr
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)  # not the 600 s of its time-out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 3, err
    assert "stopped by signal 15 while waiting for nobody" in err, err


def test_node_alone_reports_a_port_in_use(port):
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        proc = subprocess.run(
            [sys.executable, "-m", "plant_server.node", "--listen", f"tcp/127.0.0.1:{port}"],
            capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 3
    assert "Address already in use" in _one_line_error(proc)


def test_a_child_that_dies_ends_the_run_and_the_log_stays_readable(tmp_path, port):
    out = tmp_path / "run"
    launcher = start_flight(port, out)
    try:
        deadline = time.monotonic() + 30
        victim = []
        while not victim and time.monotonic() < deadline:
            victim = pids_with("flightsw.node", f"127.0.0.1:{port + 1}")
            time.sleep(0.1)
        assert victim, "flightsw never started"
        wait_for_flight_time(port, seconds=1.0)
        os.kill(victim[0], signal.SIGKILL)
        _, err = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode == 1
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "flightsw exited with code -9" in lines[0], err
    # The others were stopped, not left running.
    assert not pids_with("plant_server.node", f"127.0.0.1:{port}")
    assert not pids_with("bridge.node", f"127.0.0.1:{port + 1}")
    # What was recorded up to the failure reads back, and says how it ended.
    msgs = read_messages(out / "flight.mcap")
    assert len(msgs[c.KEY_IMU]) > 50
    s = summarize(out / "flight.mcap")
    assert s["end_reason"].startswith("error")
    assert 1.0 < s["sim_time_s"] < 30.0
