"""The HIL line's rules and its signing, each as the README states it: an IMU period that is
not whole microseconds refused, a line too slow for the traffic warned about, no flight before
the flight computer's first heartbeat, the flight computer's ``--data-timeout``, what an
earlier session left in the port discarded, frames the port cannot take dropped and counted
(never waited for), and MAVLink 2 signing both ways. Real pseudo-terminals, real processes,
real pymavlink frames."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
import tty
from pathlib import Path

import pytest

from bridge.wire import contract as c
from bridge.wire.mavlink import Encoder

from sitl_helpers import ROOT, arc_sitl, free_port_pair, pty_link, read_messages, scenario_copy

pytestmark = pytest.mark.integration

BAUD = 230400
KEY = bytes(range(1, 33))


@pytest.fixture
def pty():
    """(master fd, the slave's device path): one end of a line, the test holding the other."""
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    os.set_blocking(master, False)
    yield master, name
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def _drain(fd: int) -> bytes:
    out = b""
    while True:
        try:
            chunk = os.read(fd, 65536)
        except (BlockingIOError, OSError):
            return out
        if not chunk:
            return out
        out += chunk


def _sample(enc: Encoder, k: int) -> bytes:
    """HIL_SENSOR of sample k at 100 Hz, the vehicle at rest."""
    return enc.hil_sensor(k * 10_000, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0), 1013.25, 0.0,
                          15.0)


def _signed_right(frame: bytes, key: bytes) -> bool:
    return bool(frame[2] & 1) and hashlib.sha256(key + frame[:-6]).digest()[:6] == frame[-6:]


# --- the bridge's side ---------------------------------------------------------------------------


def test_an_imu_period_that_is_not_whole_microseconds_is_refused(tmp_path):
    sc = scenario_copy(tmp_path, lambda t: t.replace("physics_rate_hz = 1000",
                                                     "physics_rate_hz = 1280")
                       .replace("imu_rate_hz = 100 ", "imu_rate_hz = 640 ")
                       .replace("control_rate_hz = 100", "control_rate_hz = 160"),
                       builtin="ksp")
    r = arc_sitl("run", "--hil", "/dev/null", "--scenario", str(sc), "--out",
                 str(tmp_path / "run"))
    assert r.returncode == 1
    assert "imu_rate_hz = 640 gives a period of 1562500 ns" in r.stderr
    assert "whole microseconds" in r.stderr
    assert not (tmp_path / "run" / "flight.mcap").exists()  # nothing started


@pytest.mark.parametrize(("baud", "warned"), [(9600, True), (BAUD, False)])
def test_a_line_too_slow_is_warned_about_and_nothing_flies_before_a_heartbeat(
        pty, tmp_path, baud, warned):
    """At 9600 baud a 100 Hz flight would need 771 % of the line down; at 230400, 32 %. With
    no flight computer on the line the bridge never announces itself, so the flight never
    starts, and says why."""
    _master, dev = pty
    out = tmp_path / "x.mcap"
    r = subprocess.run([sys.executable, "-m", "bridge.node", "--hil", f"{dev}:{baud}",
                        "--scenario", "ksp", "--out", str(out), "--startup-timeout", "1"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 3, r.stderr
    assert (f"warning: at {baud} baud the flight's traffic fills 771 % of the line down"
            in r.stderr) == warned
    assert f"no HEARTBEAT from the flight computer on {dev}:{baud} within 1 s" in r.stderr
    msgs = read_messages(out)  # the log is closed and readable, and holds no flight
    assert c.KEY_IMU not in msgs and c.KEY_BRIDGE_REPORT in msgs


def test_what_an_earlier_session_left_in_the_port_is_discarded_on_opening(pty):
    from bridge.hil import SerialLine

    master, dev = pty
    enc = Encoder()
    stale = b"".join(enc.heartbeat() for _ in range(20))
    os.write(master, stale)  # bytes of an earlier session, waiting in the port
    got: list[bytes] = []
    line = SerialLine(dev, BAUD, got.append)
    try:
        fresh = enc.statustext("this session")
        os.write(master, fresh)
        deadline = time.monotonic() + 60.0  # only against a hang
        while sum(map(len, got)) < len(fresh) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert b"".join(got) == fresh
    finally:
        line.close()


def test_frames_the_port_cannot_take_are_dropped_and_counted_never_waited_for(pty):
    """Nobody reads the other end: the port's buffer fills, the writer thread's writes time
    out, the bounded queue fills, and every further frame is refused at once and counted."""
    from bridge.hil import SerialLine

    master, dev = pty
    line = SerialLine(dev, BAUD, lambda _b: None, write_timeout_s=0.2)
    frame = _sample(Encoder(), 0)
    try:
        taken = [line.write(frame) for _ in range(5000)]  # 370 kB: more than any buffer
        assert taken.count(False) == line.queue_full > 0
        assert taken.count(True) >= line.QUEUE_FRAMES
    finally:
        os.close(master)  # the writer's last frames fail at once instead of timing out
        line.close()


# --- the flight computer's side -----------------------------------------------------------------


def _flight_computer(dev: str, *extra: str) -> subprocess.Popen:
    fc = subprocess.Popen([sys.executable, "-m", "flightsw.node", "--scenario", "ksp", "--serial",
                           dev, *extra], cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    assert "flying on" in fc.stderr.readline()  # the port is open (and was emptied)
    return fc


def test_the_flight_computer_stops_when_the_data_stops(pty):
    """--data-timeout: ten samples, then none; it stops with an error after 1 s, and says how
    many it had."""
    master, dev = pty
    fc = _flight_computer(dev, "--data-timeout", "1")
    try:
        enc = Encoder(component_id=240)
        os.write(master, b"".join(_sample(enc, k) for k in range(10)))
        out, err = fc.communicate(timeout=60)
    finally:
        if fc.poll() is None:
            fc.kill()
    assert fc.returncode == 1
    assert f"error: no sensor data on {dev} for 1 s" in err
    k = json.loads(out)["counters"]
    assert k["samples"] == k["steps"] - k["timer_steps"] == 10  # it answered the ten ...
    assert k["timer_steps"] > 0 and k["failsafes"] == 1  # ... then its timer ran on, to the
    assert _drain(master)  # stale-gyro failsafe


def test_the_flight_computer_gives_up_when_no_data_ever_comes(pty):
    _master, dev = pty
    fc = _flight_computer(dev, "--startup-timeout", "1")
    out, err = fc.communicate(timeout=60)
    assert fc.returncode == 1
    assert f"error: no sensor data on {dev} within 1 s" in err
    assert json.loads(out)["counters"]["samples"] == 0


# --- signing on the line ------------------------------------------------------------------------


def _stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
            try:
                p.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()


@pytest.fixture
def key_file(tmp_path) -> Path:
    p = tmp_path / "hil.key"
    p.write_text(KEY.hex() + "\n")
    return p


def test_a_signed_line_flies_with_flightsw_signing_too(tmp_path, key_file):
    """--signing-key on both ends: every HIL_SENSOR the bridge wrote is signed with the key,
    and the flight computer, taking only signed frames, flew every sample."""
    link, a, b = pty_link(baud=BAUD)
    fc = _flight_computer(b, "--signing-key", str(key_file))
    try:
        run = arc_sitl("run", "--hil", f"{a}:{BAUD}", "--scenario", "ksp", "--max-time", "2",
                       "--signing-key", str(key_file), "--out", str(tmp_path / "run"),
                       "--no-plot", "--port", str(free_port_pair()))
        fc_out, fc_err = fc.communicate(timeout=60)
    finally:
        _stop(fc, link)
    assert run.returncode == 0, run.stderr
    assert fc.returncode == 0, fc_err
    frames = [raw for _, raw in read_messages(tmp_path / "run" / "flight.mcap")[c.KEY_HIL_MAVLINK]]
    assert len(frames) == 201  # 200 samples and the end of the flight
    assert all(_signed_right(f, KEY) for f in frames)
    k = json.loads(fc_out)["counters"]
    assert 0 < k["samples"] <= 200 and k["unsigned"] == k["bad_signature"] == 0
    h = json.loads((tmp_path / "run" / "summary.json").read_text())["hil"]
    assert h["dropped_unsigned"] == h["dropped_bad_signature"] == 0
    assert h["commands"] + h["dropped_missing_commands"] == 200 and h["commands"] > 0


def test_a_signing_flight_computer_takes_no_unsigned_sample(tmp_path, key_file):
    """The bridge has no key: the flight computer drops each of its samples as unsigned and
    never flies (it is stopped when the flight is over)."""
    link, a, b = pty_link(baud=BAUD)
    fc = _flight_computer(b, "--signing-key", str(key_file))
    try:
        run = arc_sitl("run", "--hil", f"{a}:{BAUD}", "--scenario", "ksp", "--max-time", "2",
                       "--out", str(tmp_path / "run"), "--no-plot", "--port",
                       str(free_port_pair()))
        fc.terminate()  # it would wait for data until its start-up timeout
        fc_out, _ = fc.communicate(timeout=60)
    finally:
        _stop(fc, link)
    assert run.returncode == 0, run.stderr
    k = json.loads(fc_out)["counters"]
    assert k["samples"] == k["steps"] == 0
    assert k["unsigned"] > 0  # what came was dropped as unsigned
    h = json.loads((tmp_path / "run" / "summary.json").read_text())["hil"]
    assert h["commands"] == 0 and h["dropped_missing_commands"] == h["samples_sent"] == 200


def test_a_signing_bridge_takes_nothing_unsigned_from_the_line(tmp_path, key_file):
    """The flight computer has no key: the bridge drops its heartbeats as unsigned, so it
    never hears one and the flight never starts."""
    link, a, b = pty_link(baud=BAUD)
    fc = _flight_computer(b)
    try:
        r = subprocess.run([sys.executable, "-m", "bridge.node", "--hil", f"{a}:{BAUD}",
                            "--scenario", "ksp", "--out", str(tmp_path / "x.mcap"),
                            "--signing-key", str(key_file), "--startup-timeout", "3"],
                           capture_output=True, text=True, cwd=ROOT, timeout=120)
    finally:
        _stop(fc, link)
    assert r.returncode == 3, r.stderr
    assert "no HEARTBEAT from the flight computer" in r.stderr
    (report,) = [json.loads(d) for _, d in
                 read_messages(tmp_path / "x.mcap")[c.KEY_BRIDGE_REPORT]]
    assert report["counters"]["dropped_hil_unsigned"] >= 1  # its heartbeats, at 1 Hz
    assert report["counters"]["hil_heartbeats"] == 0
