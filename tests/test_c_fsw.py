"""The C loop as a HIL flight computer (``flightsw/c/build/arc-fsw-c``), a real process on
real sockets, against a pymavlink peer that speaks as the bridge does: each IMU sample goes
down as ``bridge.wire.hil_protocol.imu_to_hil`` and ``Encoder.hil_sensor`` make it
(``bridge.hil.HilLink.send_sample``), the flight ends with ``END_TEXT``. The commands that
come back are checked against ``flightsw.core.control_step`` on the samples the program got,
within ``float32_bound``'s bound, period for period. The flight runs on the plain build and
on the build under AddressSanitizer and UndefinedBehaviorSanitizer."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest

from bridge.wire import scenario as scn
from bridge.wire.hil_protocol import BRIDGE_COMPONENT, END_TEXT, PEER_DONE
from bridge.wire.ingress import HIL_FROM_FLIGHT_COMPUTER, Inbound
from bridge.wire.mavlink import Encoder, mavlink2
from bridge.wire.units import from_body
from flightsw import c_law
from flightsw.core import make_config
from flightsw.serial_link import sample_time
from plant_server.vehicles.rocket import ImuSample, hil_to_imu, imu_to_hil

from float32_bound import LoopMirror, float32_config
from sitl_helpers import own_ports

pytestmark = pytest.mark.integration

WAIT_S = 20.0  # the longest wait for any one answer; never reached unless something is wrong
STALE_TEXT = "FAILSAFE no gyro for 3 periods: fins neutral"
CLEARED_TEXT = "FAILSAFE cleared: control resumed"
# the Python loop reads the gyro as the bridge's deg/s converted there and back: float64
# roundings (four at most) away from the float32 the C program reads off the wire
ERR_M_REL = 2.0 ** -50
# a loaded machine may stall the test for a while: the program must not give up on it
PATIENT = ("--data-timeout", "60", "--startup-timeout", "60")


@pytest.fixture(scope="module")
def vanguard():
    """The Vanguard with the thesis's fixed PI, the gains arc-fsw-c flies by default."""
    return scn.load("vanguard", ["controller.preset='pi-vanguard'"])


def _compiler_or_skip() -> None:
    if c_law.compiler() is None:
        pytest.skip("no C compiler: set CC or install cc to build flightsw/c")


@pytest.fixture(scope="module")
def plain() -> Path:
    _compiler_or_skip()
    c_law.build()
    return c_law.PROGRAM


@pytest.fixture(scope="module", params=["plain", "sanitized"])
def program(request) -> tuple[Path, dict | None]:
    _compiler_or_skip()
    if request.param == "plain":
        c_law.build()
        return c_law.PROGRAM, None
    c_law.build("asan")
    return c_law.SANITIZED / "arc-fsw-c", c_law.sanitizer_env()


def _start(path: Path, link: str, *flags: str, env=None) -> subprocess.Popen:
    proc = subprocess.Popen([str(path), link, *flags], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    line = proc.stderr.readline()  # the link is open once it says so
    assert line.startswith("arc-fsw-c: flying on"), line + proc.stderr.read()
    return proc


class Peer:
    """The bridge's end, with pymavlink: everything received is kept in arrival order."""

    def __init__(self, url: str):
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(url, source_system=1,
                                               source_component=BRIDGE_COMPONENT,
                                               dialect="common")
        self.encoder = Encoder(component_id=BRIDGE_COMPONENT)
        self.received: list = []

    def wait_for(self, what, timeout_s: float = WAIT_S):
        """Receive until a message satisfies ``what``; it is returned (and kept)."""
        import time

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            self.received.append(msg)
            if what(msg):
                return msg
        raise AssertionError(f"nothing matching came within {timeout_s} s; last received: "
                             f"{[m.get_type() for m in self.received[-5:]]}")

    def command_for(self, t_us: int):
        return self.wait_for(lambda m: m.get_type() == "ACTUATOR_OUTPUT_STATUS"
                             and m.time_usec == t_us)

    def send(self, frame: bytes) -> None:
        self.conn.write(frame)

    def end(self) -> dict[str, int]:
        """END_TEXT as the bridge sends it; the program's counters, up to PEER_DONE."""
        self.send(self.encoder.statustext(END_TEXT, mavlink2.MAV_SEVERITY_NOTICE))
        self.wait_for(lambda m: m.get_type() == "NAMED_VALUE_INT" and m.name == PEER_DONE)
        return {m.name: m.value for m in self.received if m.get_type() == "NAMED_VALUE_INT"}

    def close(self) -> None:
        self.conn.close()


class Flight:
    """The samples of a flight, in the Vanguard's own gyro unit (deg/s), as the plant makes
    them and the bridge sends them."""

    def __init__(self, sc, peer: Peer):
        self.sc, self.peer = sc, peer
        self.period_ns = sc.timing.imu_period_ns
        self.sent: dict[int, ImuSample] = {}  # t_ns -> the sample as the program reads it

    def frame(self, k: int, rate_rad_s: float) -> tuple[int, bytes]:
        t_ns = k * self.period_ns
        sensors = self.sc.sensors
        gyro = from_body((rate_rad_s, 0.0, 0.0), sensors.gyro.unit, sensors.gyro.axes)
        accel = from_body((0.0, 0.0, -9.80665), sensors.accel.unit, sensors.accel.axes)
        sample = ImuSample(seq=k, t_ns=t_ns, gyro=gyro, accel=accel, baro_alt_m=120.0,
                           diff_pressure_pa=800.0)
        acc, gyr, p_hpa, alt, temp, dp_hpa = imu_to_hil(sample, sensors)
        return t_ns, self.peer.encoder.hil_sensor(t_ns // 1000, acc, gyr, p_hpa, alt, temp,
                                                  dp_hpa)

    def fly(self, k: int, rate_rad_s: float):
        """Send sample k and wait for its command."""
        t_ns, frame = self.frame(k, rate_rad_s)
        msg = mavlink2.MAVLink(None).decode(bytearray(frame))  # what the program reads
        seq, t = sample_time(msg.time_usec, self.period_ns)
        self.sent[t] = hil_to_imu(msg, self.sc.sensors, seq, t)
        self.peer.send(frame)
        return self.peer.command_for(t_ns // 1000)


def _last_command(received: list):
    return next(m for m in reversed(received) if m.get_type() == "ACTUATOR_OUTPUT_STATUS")


def _rate(k: int) -> float:
    """A roll rate that drives the fins into their stops and back out [rad/s]."""
    return 0.12 * math.sin(2 * math.pi * k / 80) + 0.02


def _check_against_the_python_loop(received: list, flight: Flight, cfg) -> LoopMirror:
    """Every command, in arrival order, against ``control_step``. A command is the answer to
    a sample when it is the last one with that sample's time; any other is the program's
    stale timer (it runs only before the sample of its time has come)."""
    commands = [i for i, m in enumerate(received) if m.get_type() == "ACTUATOR_OUTPUT_STATUS"]
    last_of = {received[i].time_usec: i for i in commands}
    mirror = LoopMirror(cfg, err_m_rel=ERR_M_REL)
    for n, i in enumerate(commands):
        msg = received[i]
        t_ns = msg.time_usec * 1000
        sample = flight.sent.get(t_ns) if last_of[msg.time_usec] == i else None
        end = commands[n + 1] if n + 1 < len(commands) else len(received)
        texts = [m.text for m in received[i + 1:end] if m.get_type() == "STATUSTEXT"]
        assert msg.active == 0b11 and msg.actuator[0] == msg.actuator[1]
        mirror.step(sample, t_ns, msg.actuator[0], None, None, texts[0] if texts else "")
    return mirror


def test_the_c_program_flies_as_the_python_loop_does(program, vanguard):
    """Every control-period sample answered at once with its own time_usec and the Python
    loop's command; the stale-gyro failsafe after 3 periods without data and its clearing;
    END_TEXT answered with the counters; duplicate and corrupted frames counted."""
    path, env = program
    port = own_ports(1)[0]  # free for TCP and UDP
    peer = Peer(f"udpin:127.0.0.1:{port}")
    proc = _start(path, f"udpout:127.0.0.1:{port}", *PATIENT, env=env)
    try:
        peer.wait_for(lambda m: m.get_type() == "HEARTBEAT")  # the peer learns the address
        flight = Flight(vanguard, peer)
        for k in range(120):
            flight.fly(k, _rate(k))
            if k == 30:  # the same sample again: dropped as a duplicate, not answered
                peer.send(flight.frame(k, _rate(k))[1])
            if k == 60:  # a frame broken on the way: a bad frame, and a gap in the sequence
                bad = bytearray(flight.frame(61, _rate(61))[1])
                bad[-1] ^= 0xFF
                peer.send(bytes(bad))
        # the failsafe three periods after the last sample: not one that a hold-up of this
        # test before that sample set off (the program's timer then ran on from sample 118)
        t_stale = (119 + 3) * flight.period_ns // 1000
        stale = peer.wait_for(lambda m: m.get_type() == "STATUSTEXT" and m.text == STALE_TEXT
                              and _last_command(peer.received).time_usec == t_stale)
        for k in range(130, 200):  # 10 samples the program never saw, then data again
            flight.fly(k, _rate(k))
        counters = peer.end()
        out, err = proc.communicate(timeout=WAIT_S)
    finally:
        proc.kill() if proc.poll() is None else None
        peer.close()
    assert proc.returncode == 0, err
    assert "runtime error" not in err and "Sanitizer" not in err, err
    report = json.loads(out)
    assert report["reason"] == "flight_over"

    received = peer.received
    mirror = _check_against_the_python_loop(received, flight, float32_config(
        make_config(vanguard)))
    commands = [m for m in received if m.get_type() == "ACTUATOR_OUTPUT_STATUS"]
    answered = {m.time_usec * 1000 for m in commands}
    assert set(flight.sent) <= answered
    # the stale timer after the answer to the last sample of the first part: held twice,
    # then neutral (the answer is the last command of its time: the timer's come first)
    t_last = 119 * flight.period_ns // 1000
    answer = max(i for i, m in enumerate(commands) if m.time_usec == t_last)
    last_fin = commands[answer].actuator[0]
    timer = [m for m in commands[answer + 1:] if m.time_usec < 130 * flight.period_ns // 1000]
    assert [m.time_usec - t_last for m in timer[:3]] == [10_000, 20_000, 30_000]
    assert last_fin != 0.0
    assert [m.actuator[0] for m in timer[:3]] == [last_fin, last_fin, 0.0]
    assert stale.severity == mavlink2.MAV_SEVERITY_CRITICAL
    assert any(m.get_type() == "STATUSTEXT" and m.text == CLEARED_TEXT for m in received)
    # the fins went into their stops and back: saturated and unsaturated commands both
    limit = math.radians(10.0)
    assert any(abs(m.actuator[0]) == pytest.approx(limit) for m in commands)
    assert any(0.0 < abs(m.actuator[0]) < 0.9 * limit for m in commands)
    servo = [m for m in received if m.get_type() == "SERVO_OUTPUT_RAW"]
    assert len(servo) == len(commands) and {s.servo1_raw for s in servo} >= {1000, 2000}

    # and the bridge's own filter of the HIL line takes every frame the program sent
    inbound = Inbound(HIL_FROM_FLIGHT_COMPUTER, sources=[(1, 1)])
    upstream = b"".join(bytes(m.get_msgbuf()) for m in received)
    assert len(inbound.feed(upstream)) == len(received) and inbound.dropped == 0

    entered = [m for m in received if m.get_type() == "STATUSTEXT"
               and m.text.startswith("FAILSAFE") and m.text != CLEARED_TEXT]
    assert counters == {"samples": 120 + 1 + 70, "lost": 10, "dup": 1, "ooo": 0,
                        "seq_gaps": 1, "bad_frames": 1, "steps": len(commands),
                        "failsafes": len(entered), PEER_DONE: 0}
    assert mirror.steps == len(commands)
    assert report["counters"]["heartbeats"] >= 1


@pytest.mark.parametrize("kind", ["udpout", "udpin", "tcp"])
def test_each_link_kind_carries_the_flight(plain, vanguard, kind):
    port = own_ports(1)[0]  # free for TCP and UDP
    ours, theirs = {"udpout": ("udpin", "udpout"), "udpin": ("udpout", "udpin"),
                    "tcp": ("tcpin", "tcp")}[kind]
    peer = Peer(f"{ours}:127.0.0.1:{port}") if kind != "udpin" else None
    proc = _start(plain, f"{theirs}:127.0.0.1:{port}", *PATIENT)
    try:
        if peer is None:  # the program listens: the peer may speak now
            peer = Peer(f"{ours}:127.0.0.1:{port}")
        else:
            peer.wait_for(lambda m: m.get_type() == "HEARTBEAT")
        flight = Flight(vanguard, peer)
        fins = [flight.fly(k, _rate(k)).actuator[0] for k in range(10)]
        counters = peer.end()
        out, err = proc.communicate(timeout=WAIT_S)
    finally:
        proc.kill() if proc.poll() is None else None
        if peer is not None:
            peer.close()
    assert proc.returncode == 0, err
    assert counters["samples"] == counters["steps"] == 10
    assert json.loads(out)["reason"] == "flight_over"
    assert len(set(fins)) > 1


def test_no_data_is_an_error_that_says_so(plain):
    port = own_ports(1)[0]  # free for TCP and UDP
    proc = _start(plain, f"udpout:127.0.0.1:{port}", "--startup-timeout", "0.3")
    out, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 1
    assert f"no sensor data on udpout:127.0.0.1:{port} within 0.3 s" in err
    assert json.loads(out)["reason"].startswith("error: no sensor data")


def test_data_that_stops_is_an_error_after_the_data_timeout(plain, vanguard):
    port = own_ports(1)[0]  # free for TCP and UDP
    peer = Peer(f"udpin:127.0.0.1:{port}")
    proc = _start(plain, f"udpout:127.0.0.1:{port}", "--data-timeout", "0.3")
    try:
        peer.wait_for(lambda m: m.get_type() == "HEARTBEAT")
        Flight(vanguard, peer).fly(0, 0.0)
        out, err = proc.communicate(timeout=WAIT_S)
    finally:
        proc.kill() if proc.poll() is None else None
        peer.close()
    assert proc.returncode == 1
    assert "no sensor data" in err and "for 0.3 s" in err
    assert json.loads(out)["counters"]["failsafes"] == 1  # the stale gyro came first


@pytest.mark.parametrize("args, message", [
    (["udpout:127.0.0.1:1", "--kp", "fast"], "--kp: expected a number"),
    (["udpout:127.0.0.1:1", "--anti-windup", "some"], "--anti-windup: expected none, clamp"),
    (["udpout:127.0.0.1:1", "--sign", "0"], "--sign: expected 1 or -1"),
    (["udpout:127.0.0.1:1", "--rate-hz", "200"], "--imu-rate-hz 100 is below"),
    (["udpout:127.0.0.1:1", "--wobble", "1"], "unknown option --wobble"),
    (["--kp", "1"], "no link given"),
])
def test_bad_arguments_are_refused_by_name(plain, args, message):
    proc = subprocess.run([str(plain), *args], capture_output=True, text=True, timeout=WAIT_S)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr


@pytest.mark.parametrize("link, message", [
    ("serial:/dev/ttyS0", "expected udpout:HOST:PORT, udpin:HOST:PORT or tcp:HOST:PORT"),
    ("udpout:127.0.0.1:port", "expected udpout:HOST:PORT with a numeric port"),
    ("tcp:127.0.0.1:{port}", "cannot connect 127.0.0.1:"),
])
def test_a_link_that_cannot_open_is_an_error_naming_it(plain, link, message):
    link = link.format(port=own_ports(1)[0])
    proc = subprocess.run([str(plain), link], capture_output=True, text=True, timeout=WAIT_S)
    assert proc.returncode == 1 and message in proc.stderr, proc.stderr
