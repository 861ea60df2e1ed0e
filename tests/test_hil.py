"""Hardware in the loop over a serial line, with real pseudo-terminals: ``arc-sitl pty-link``
joins two ptys at a baud rate, ``arc-sitl run --hil`` runs plant and bridge on one side, and on
the other the flight software (``flightsw --serial``) or a scripted MAVLink flight computer
flies, reachable by nothing but serial MAVLink."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from bridge.wire import contract as c
from bridge.wire.ingress import Decoder
from plant_server.vehicles.rocket import ImuSample

from sitl_helpers import ROOT, arc_sitl, free_port_pair, pty_link, read_messages, stop_link

pytestmark = pytest.mark.integration

BAUD = 230400
FLIGHT_S = "4"
# HIL against the same flight over Zenoh in real time, the RMS roll rate over the flight:
# - the KSP rocket's calm PI (the default suite's 4 s flights): within 50 % of the Zenoh run's.
#   Idle, both give 0.058 rad/s; a loaded machine delays one run's commands more than the
#   other's, by up to 15 % seen. A flight computer reading the wrong axis, unit or sign is
#   off by far more (or does not hold the roll at all);
# - the default Vanguard flight to apogee (slow) is held to its verdict instead (see there).
RMS_TOLERANCE_KSP = 0.50


def _roll_rates(path: Path) -> np.ndarray:
    rows = sorted((json.loads(d) for _, d in read_messages(path)[c.KEY_TRUTH]),
                  key=lambda r: r["seq"])
    return np.array([r["roll_rate_rad_s"] for r in rows])


def _fly_hil(out: Path, peer_cmd: list[str], *extra: str):
    link, a, b = pty_link(baud=BAUD)
    peer = subprocess.Popen([*peer_cmd, b], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    run = arc_sitl("run", "--hil", f"{a}:{BAUD}", "--out", str(out), "--no-plot",
                   "--port", str(free_port_pair()), *extra, timeout=120)
    peer_out, peer_err = peer.communicate(timeout=60)  # it stops at the end of the flight
    link_err = stop_link(link)
    assert run.returncode == 0, run.stderr
    return run, peer, peer_out, peer_err, link_err


@pytest.fixture(scope="module")
def hil(tmp_path_factory):
    out = tmp_path_factory.mktemp("hil")
    run, fc, fc_out, fc_err, link_err = _fly_hil(
        out, [sys.executable, "-m", "flightsw.node", "--scenario", "ksp", "--serial"],
        "--scenario", "ksp", "--max-time", FLIGHT_S)
    assert fc.returncode == 0, fc_err
    return out, json.loads((out / "summary.json").read_text()), json.loads(fc_out), link_err


@pytest.fixture(scope="module")
def zenoh_realtime(tmp_path_factory):
    out = tmp_path_factory.mktemp("zenoh-rt")
    proc = arc_sitl("run", "--scenario", "ksp", "--mode", "realtime", "--max-time", FLIGHT_S,
                    "--out", str(out), "--no-plot", "--port", str(free_port_pair()))
    assert proc.returncode == 0, proc.stderr
    return out


def test_the_flight_software_is_reached_only_over_the_serial_line(hil):
    out, s, fc, link_err = hil
    assert set(s["processes"]) == {c.NODE_PLANT, c.NODE_BRIDGE}  # no flightsw on Zenoh
    assert s["mode"] == "realtime hil" and s["end_reason"] == "max_time"
    msgs = read_messages(out / "flight.mcap")
    assert c.KEY_FSW_CONTROL not in msgs
    sources = set()
    for _t, raw in msgs[c.KEY_FSW_MAVLINK]:
        for m in Decoder().feed(raw):
            if m.get_type() == "ACTUATOR_OUTPUT_STATUS":
                sources.add((m.get_srcSystem(), m.get_srcComponent()))
    assert sources == {(1, 1)}  # the flight computer's commands, as read off the line
    assert len(msgs[c.KEY_HIL_MAVLINK]) == s["hil"]["samples_sent"] + 1  # and the end
    assert fc["reason"] == "flight_over"
    _check_every_command_is_counted(s["hil"], fc["counters"])
    assert "relayed" in link_err


def _lost_up(h: dict) -> int:
    """Frames of the flight computer's that the bridge saw lost or broken on the line."""
    return (h["dropped_seq_gaps"] + h["dropped_bad_crc"] + h["dropped_truncated"]
            + h["dropped_garbage_runs"])


def _check_every_command_is_counted(h: dict, fc: dict) -> None:
    """The books of both ends balance, however the machine's timing went. The flight computer
    steps once per control sample and once per timer period that passed without one (a late
    sample, or the time between the last sample and the end of the flight), and each step
    sends one command; the bridge counts each command it reads exactly once: it answers a
    sample (``commands``), answers one already answered (``duplicate_commands``: a timer
    step's stand-in came first), or names no sample sent yet or at all
    (``unmatched_commands``). Only frames lost on the line, which the bridge counts too, may
    be missing."""
    assert h["peer_steps"] == fc["steps"] and h["peer_samples"] == fc["samples"]
    counted = h["commands"] + h["duplicate_commands"] + h["unmatched_commands"]
    assert counted <= fc["steps"] <= counted + _lost_up(h)
    # every control sample the flight computer took (all of them: 100 Hz IMU and loop) is a
    # step of its own, the rest are the timer's
    assert fc["steps"] - fc["timer_steps"] == fc["samples"] - fc["dup"] - fc["ooo"]
    # a command that names no sample of the flight can only be a timer's stand-in
    assert h["unmatched_commands"] <= fc["timer_steps"]
    # every sample sent is answered or counted as missing, and a missing answer has a cause
    # on the line: its sample lost on the way down, or its command on the way up
    assert h["commands"] + h["dropped_missing_commands"] == h["samples_sent"]
    lost_down = h["samples_sent"] - fc["samples"]
    assert h["dropped_missing_commands"] <= lost_down + _lost_up(h)


def test_hil_keeps_the_roll_rate_as_the_zenoh_flight_does(hil, zenoh_realtime):
    """The KSP rocket, 4 s in real time, over serial MAVLink and over Zenoh."""
    out, _, _, _ = hil
    p_hil = _roll_rates(out / "flight.mcap")
    p_zenoh = _roll_rates(zenoh_realtime / "flight.mcap")
    rms_hil, rms_zenoh = (float(np.sqrt(np.mean(p ** 2))) for p in (p_hil, p_zenoh))
    assert rms_hil == pytest.approx(rms_zenoh, rel=RMS_TOLERANCE_KSP)
    assert np.max(np.abs(p_hil)) < 0.2  # the stabiliser offset, held by the PI


def test_the_link_reports_latency_and_losses(hil):
    _, s, fc, _ = hil
    h, k = s["hil"], fc["counters"]
    # a HIL_SENSOR frame and the answering commands cannot cross a 230400 baud line faster
    # than their bits do: 74 + 52 bytes at 10 bits each (how much longer it takes is the
    # machine's, and is reported, not judged here)
    wire_s = (74 + 52) * 10 / BAUD
    assert wire_s <= h["latency_median_s"] <= h["latency_p99_s"] <= h["latency_max_s"]
    assert h["samples_sent"] == 400  # 4 s of flight at 100 Hz, whatever the machine
    _check_every_command_is_counted(h, k)
    # what each end counted of the other's losses is what the other end reports
    assert h["dropped_peer_seq_gaps"] == k["seq_gaps"]
    assert h["dropped_peer_lost"] == k["lost"] and h["dropped_peer_bad_frames"] == k["bad_frames"]
    assert h["heartbeat_losses"] == 0 and h["commands_ignored"] == 0


# A flight computer that commands +5 deg to every sample and sends its heartbeat at 4 Hz of
# the flight's time, except from 1 s to 3 s.
SILENT_PEER = textwrap.dedent("""
    import os, sys, time, math, select
    os.environ["MAVLINK20"] = "1"
    import serial
    from pymavlink.dialects.v20 import common as mavlink2
    port = serial.Serial(sys.argv[1], 230400, timeout=0)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    parse = mavlink2.MAVLink(None); parse.robust_parsing = True
    fin = math.radians(5.0)
    def send(msg):
        port.write(msg.pack(mav)); mav.seq = (mav.seq + 1) % 256
    def heartbeat():
        send(mav.heartbeat_encode(mavlink2.MAV_TYPE_ROCKET, 0, 0, 0, 4))
    t_sim, slot, start = None, -1, time.time()
    while time.time() - start < 120:  # it ends on the bridge's "flight over", not a silence
        if t_sim is None and time.time() * 4 // 1 != slot:  # before the flight: wall clock
            slot = time.time() * 4 // 1; heartbeat()
        if not select.select([port.fileno()], [], [], 0.05)[0]:
            continue
        data = port.read(port.in_waiting or 1)
        for m in parse.parse_buffer(data) or ():
            if m.get_type() == "STATUSTEXT" and "flight over" in m.text:
                sys.exit(0)
            if m.get_type() != "HIL_SENSOR":
                continue
            t_sim = m.time_usec * 1e-6
            send(mav.actuator_output_status_encode(m.time_usec, 3, [fin, fin] + [0.0] * 30))
            s = int(t_sim * 4)
            if s != slot:
                slot = s
                if not 1.0 <= t_sim < 3.0:
                    heartbeat()
    sys.exit(1)
""")


def _runs(values: list[float]) -> list[tuple[float, int]]:
    """(value, index of its first row) of each run of equal values, in order."""
    return [(v, i) for i, v in enumerate(values) if i == 0 or values[i - 1] != v]


def test_heartbeat_loss_puts_the_fins_to_neutral_until_it_is_back(tmp_path):
    """What follows from the order of events, whatever the machine's timing: the loss can only
    be seen after the last beat before the silence (0.75 s), the return only after the first
    beat after it (3.0 s); the fins go neutral at the loss, stay there until the return, and
    follow the peer's +5 deg before and after."""
    _run, peer, _out, peer_err, _ = _fly_hil(
        tmp_path, [sys.executable, "-c", SILENT_PEER], "--max-time", "4.5",
        "--hil-heartbeat-timeout", "0.8")
    assert peer.returncode == 0, peer_err
    s = json.loads((tmp_path / "summary.json").read_text())
    h = s["hil"]
    assert h["heartbeat_losses"] == 1
    kinds = [(e["kind"], e["t_s"]) for e in s["link_events"]]
    assert [k for k, _ in kinds] == ["heartbeat_lost", "heartbeat_back"]
    (_, t_lost), (_, t_back) = kinds
    assert 0.75 < t_lost < 3.0 <= t_back < 4.5  # 3.0: its beat came before the next sample
    # one neutral command at the loss and one with every sample sent until the return
    assert h["neutral_commands"] == 1 + round((t_back - t_lost) * 100)
    assert 0 < h["commands_ignored"] <= h["commands"]  # the peer's, while it was not trusted
    truth = sorted((json.loads(d) for _, d in read_messages(tmp_path / "flight.mcap")
                    [c.KEY_TRUTH]), key=lambda r: r["seq"])
    five = float(np.float32(np.radians(5.0)))
    fins = [r["fin_cmd_rad"] for r in truth]
    times = [r["t_ns"] * 1e-9 for r in truth]
    runs = _runs(fins)
    # neutral on the pad until the first command, +5 deg, neutral, +5 deg again
    assert [v for v, _ in runs] == [0.0, five, 0.0, five]
    (_, _), (_, _), (_, i_neutral), (_, i_back) = runs
    assert times[i_neutral] >= t_lost and times[i_back] >= t_back  # caused, never early
    texts = [m.text for _, raw in read_messages(tmp_path / "flight.mcap")[c.KEY_BRIDGE_MAVLINK]
             for m in Decoder().feed(raw) if m.get_type() == "STATUSTEXT"]
    assert texts == ["HIL heartbeat lost 0.8 s: fins neutral",
                     "HIL heartbeat back: commands resumed"]


@pytest.mark.slow
def test_whole_default_flight_in_hil_settles_the_roll_as_over_zenoh(tmp_path):
    """The default flight to apogee, twice in real time: over serial MAVLink and over Zenoh."""
    _run, fc, fc_out, fc_err, _ = _fly_hil(
        tmp_path / "hil", [sys.executable, "-m", "flightsw.node", "--serial"])
    assert fc.returncode == 0, fc_err
    proc = arc_sitl("run", "--mode", "realtime", "--out", str(tmp_path / "zenoh"), "--no-plot",
                    "--port", str(free_port_pair()))
    assert proc.returncode == 0, proc.stderr
    s_hil = json.loads((tmp_path / "hil" / "summary.json").read_text())
    s_zenoh = json.loads((tmp_path / "zenoh" / "summary.json").read_text())
    assert s_hil["end_reason"] == s_zenoh["end_reason"] == "apogee"
    p_hil = _roll_rates(tmp_path / "hil" / "flight.mcap")
    p_zenoh = _roll_rates(tmp_path / "zenoh" / "flight.mcap")
    rms = [float(np.sqrt(np.mean(p ** 2))) for p in (p_hil, p_zenoh)]
    # What holds however loaded the machine: both settle the roll by apogee. A real-time loop
    # flies as well as the machine keeps its deadlines: when it did (no missed deadline over
    # Zenoh; over serial every answer within a control period), the flight is under control
    # by the scenario's own verdict (roll rate under 1 rad/s, fins off their stops); a
    # machine too busy for that delays the commands through max-q and is only reported.
    assert s_hil["final_abs_roll_rate_rad_s"] < 0.05 and s_zenoh["final_abs_roll_rate_rad_s"] < 0.05
    if s_zenoh["missed_deadlines"] == 0:
        assert s_zenoh["verdict"]["under_control"], s_zenoh["verdict"]
    if s_hil["hil"].get("latency_max_s", 1.0) < 0.01:
        assert s_hil["verdict"]["under_control"], s_hil["verdict"]
    h = s_hil["hil"]
    assert h["dropped_missing_commands"] <= 0.01 * h["samples_sent"]
    print(json.dumps({"rms_hil": rms[0], "rms_zenoh": rms[1], "hil": h,
                      "verdicts": [s_hil["verdict"], s_zenoh["verdict"]],
                      "missed_deadlines_zenoh": s_zenoh["missed_deadlines"],
                      "final": [s_hil["final_abs_roll_rate_rad_s"],
                                s_zenoh["final_abs_roll_rate_rad_s"]]}))


def test_a_receiver_that_does_not_read_loses_bytes_and_never_holds_the_sender_back():
    """pty-link behaves as a cable: a full receiving side drops what is due there."""
    import os
    import threading
    import time

    from bridge.tools.ptylink import PtyLink

    link = PtyLink(baud=0)
    runner = threading.Thread(target=link.run, daemon=True)
    runner.start()
    try:
        fd = os.open(link.names[0], os.O_RDWR | os.O_NOCTTY)  # side A writes; B never reads
        os.set_blocking(fd, False)
        written, deadline = 0, time.monotonic() + 120.0  # only against a hang
        while written < 1_000_000 and time.monotonic() < deadline:
            try:
                written += os.write(fd, b"\xfd" * 4096)
            except BlockingIOError:
                time.sleep(0.001)
        assert written >= 1_000_000  # the sender was never stopped for good
        ab = link.dirs[0]
        while (ab.bytes < written or ab.pending) and time.monotonic() < deadline:
            time.sleep(0.01)  # until the relay has taken, and dealt with, every byte
        assert ab.bytes == written
        assert ab.overrun > 900_000  # B's buffer holds a few kB; the rest is lost
        os.close(fd)
    finally:
        link.stop.set()
        runner.join(timeout=5)
        link.close()
    assert "overrun" in link.report()


def test_a_flight_computer_killed_mid_flight_neither_stalls_the_bridge_nor_flies_again(
        tmp_path):
    """kill -9 of flightsw --serial: its heartbeat is lost, the fins go neutral, the flight
    runs to its end in its own time, and a run after it on the same line does not fly on the
    bytes the first left there. (A timeout of two beats of its 1 Hz heartbeat: at one, a beat
    a few milliseconds late would already count as a loss.)"""
    from bridge.tools.bench import wait_for_flight_time

    link, a, b = pty_link(baud=BAUD)
    port = free_port_pair()
    fc = subprocess.Popen([sys.executable, "-m", "flightsw.node", "--scenario", "ksp",
                           "--serial", b], cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    run = subprocess.Popen([sys.executable, "-m", "bridge.tools.cli", "run", "--hil", f"{a}:{BAUD}",
                            "--scenario", "ksp", "--max-time", "8", "--hil-heartbeat-timeout",
                            "2", "--out", str(tmp_path / "run"), "--no-plot", "--port",
                            str(port)], cwd=ROOT, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        wait_for_flight_time(port, 3.0)  # mid-flight by the flight's own clock
        fc.kill()
        fc.wait(timeout=30)
        # the launcher's own deadline ends a run whose bridge stalled, as an error
        _, err = run.communicate(timeout=240)
        # the next flight on the same line, with a new flight computer
        fc2 = subprocess.Popen([sys.executable, "-m", "flightsw.node", "--scenario", "ksp",
                                "--serial", b], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
        run2 = arc_sitl("run", "--hil", f"{a}:{BAUD}", "--scenario", "ksp", "--max-time", "2",
                        "--out", str(tmp_path / "run2"), "--no-plot", "--port",
                        str(free_port_pair()))
        fc2_out, fc2_err = fc2.communicate(timeout=60)
    finally:
        for p in (fc, run):
            if p.poll() is None:
                p.kill()
        stop_link(link)
    assert run.returncode == 0, err
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    h = s["hil"]
    assert s["end_reason"] == "max_time" and h["samples_sent"] == 800
    assert h["heartbeat_losses"] == 1
    ((kind, t_lost),) = [(e["kind"], e["t_s"]) for e in s["link_events"]]
    assert kind == "heartbeat_lost" and 3.0 <= t_lost < 8.0
    # neutral at the loss and with every sample after it, to the end (t = 7.99 s)
    assert h["neutral_commands"] == 1 + round((7.99 - t_lost) * 100)
    truth = sorted((json.loads(d) for _, d in read_messages(tmp_path / "run" / "flight.mcap")
                    [c.KEY_TRUTH]), key=lambda r: r["seq"])
    after = [r["fin_cmd_rad"] for r in truth if r["t_ns"] * 1e-9 >= t_lost]
    assert set(after[after.index(0.0):]) == {0.0}  # once neutral, neutral to the end
    # what the bridge could not write is counted, never waited for
    assert h["dropped_write_queue_full"] + h["dropped_write_timeouts"] < h["samples_sent"]

    assert run2.returncode == 0, run2.stderr
    assert fc2.returncode == 0, fc2_err
    s2 = json.loads((tmp_path / "run2" / "summary.json").read_text())
    k2 = json.loads(fc2_out)["counters"]
    # the samples the first flight left in the line were discarded when the second flight
    # computer opened it: had it taken one (t up to 8 s), every sample of this 2 s flight
    # would have been out of order
    assert k2["ooo"] == k2["dup"] == 0
    assert 0 < k2["samples"] <= s2["hil"]["samples_sent"] == 200
    _check_every_command_is_counted(s2["hil"], k2)


def test_only_commands_that_answer_a_sample_of_this_flight_reach_the_fins(tmp_path):
    """A command whose time_usec names no sample the bridge sent (stale bytes of an earlier
    flight, or a forged one) is counted and never published; one that answers is, once."""
    import math
    import os
    import threading
    import time

    from bridge.hil import HilLink
    from bridge.tools.ptylink import PtyLink
    from bridge.wire import scenario as scn
    from bridge.wire.mavlink import Encoder

    link = PtyLink(baud=0)
    runner = threading.Thread(target=link.run, daemon=True)
    runner.start()
    published: list[int] = []
    sc = scn.load("ksp")
    hil = HilLink(f"{link.names[0]}:{BAUD}", sc, 3.0,
                  lambda payload, t_ns: published.append(t_ns))
    fd = os.open(link.names[1], os.O_RDWR | os.O_NOCTTY)
    try:
        sample = ImuSample(seq=0, t_ns=20_000_000, gyro=(0.1, 0.0, 0.0),
                           accel=(9.8, 0.0, 0.0), baro_alt_m=0.0, diff_pressure_pa=0.0)
        hil.send_sample(sample)
        fc = Encoder()  # the flight computer, system 1 component 1
        os.write(fd, fc.fin_command(999_000, [0.1, 0.1], math.radians(10)))  # never sent
        os.write(fd, fc.fin_command(20_000, [0.1, 0.1], math.radians(10)))  # answers it
        os.write(fd, fc.fin_command(20_000, [0.1, 0.1], math.radians(10)))  # again
        deadline = time.monotonic() + 60.0  # only against a hang
        while time.monotonic() < deadline and hil.counters["hil_duplicate_commands"] == 0:
            time.sleep(0.01)
        assert published == [20_000_000]
        assert hil.counters["hil_unmatched_commands"] == 1
        assert hil.counters["hil_commands"] == 1
        assert hil.counters["hil_duplicate_commands"] == 1
    finally:
        os.close(fd)
        hil.close()
        link.stop.set()
        runner.join(timeout=5)
        link.close()


def test_the_end_of_a_flight_waits_for_a_live_flight_computer_s_counters():
    """A flight computer slow to answer the end (a loaded machine) is waited for as long as
    its heartbeat is alive: its counters still reach the report. One without a heartbeat is
    not waited for long."""
    import os
    import threading
    import time

    from bridge.hil import HilLink
    from bridge.tools.ptylink import PtyLink
    from bridge.wire import scenario as scn
    from bridge.wire.hil_protocol import PEER_DONE
    from bridge.wire.mavlink import Encoder

    link = PtyLink(baud=0)
    runner = threading.Thread(target=link.run, daemon=True)
    runner.start()
    sc = scn.load("ksp")
    hil = HilLink(f"{link.names[0]}:{BAUD}", sc, 1.0, lambda payload, t_ns: None)
    fd = os.open(link.names[1], os.O_RDWR | os.O_NOCTTY)
    fc = Encoder()  # the flight computer, system 1 component 1
    stop = threading.Event()

    def slow_flight_computer():
        """Beats at 5 Hz; answers the end 1.5 s after it sees it (more than the old fixed
        wait of 1 s and the 0.5 s grace; a loaded machine only makes the answer later)."""
        answer_at = None
        while not stop.is_set():
            os.write(fd, fc.heartbeat())
            try:
                seen = os.read(fd, 4096)
            except BlockingIOError:
                seen = b""
            if answer_at is None and b"flight over" in seen:
                answer_at = time.monotonic() + 1.5
            if answer_at is not None and time.monotonic() >= answer_at:
                os.write(fd, fc.named_value_int(0, "steps", 123)
                         + fc.named_value_int(0, PEER_DONE, 0))
                return
            stop.wait(0.2)

    os.set_blocking(fd, False)
    peer = threading.Thread(target=slow_flight_computer, daemon=True)
    try:
        peer.start()
        assert hil.wait_for_heartbeat(60.0)
        hil.end(grace_s=0.5)
        counters, _ = hil.report()
        assert hil.peer_done.is_set() and counters["hil_peer_steps"] == 123
        stop.set()
        peer.join(timeout=30)
        # now nobody beats: after the heartbeat timeout the end waits only its grace
        while time.monotonic() - hil.last_heartbeat <= hil.heartbeat_timeout_s:
            time.sleep(0.05)
        hil.peer_done.clear()
        t0 = time.monotonic()
        hil.end(grace_s=0.5)
        assert not hil.peer_done.is_set() and time.monotonic() - t0 < 5.0  # not the limit
    finally:
        stop.set()
        os.close(fd)
        hil.close()
        link.stop.set()
        runner.join(timeout=5)
        link.close()
