"""Flight software outside the stack, over a HIL socket: ``arc-sitl run --hil udpin:... (or
tcpin:) --fsw-exec COMMAND``, real processes on real loopback sockets.

The C program (``flightsw/c/build/arc-fsw-c``) flies the Vanguard (the thesis's fixed PI, its
default gains) and the KSP flight in lockstep and in real time, against the Python loop's
flight of the same scenario and gains; a scripted
peer (``tests/hil_peer.py``, on pymavlink's own connection) hangs, falls silent, answers late
or sends garbage. Lockstep flights run whole at full speed; the long real-time one is slow.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.wire import contract as c
from flightsw import c_law

from sitl_helpers import ROOT, arc_sitl, own_ports, read_messages

pytestmark = pytest.mark.integration

KSP_FLAGS = "--kp 1.11 --ki 0.666 --unit-deg 10 --max-rate 30"  # arc-fsw-c for pi-ksp
PEER = f"{sys.executable} {ROOT / 'tests' / 'hil_peer.py'} {{url}}"
# The RMS roll rate of the C program's flight against the Python loop's (docs/hil-protocol.md,
# "Measured"):
# - lockstep, within 1 % of the in-process flight: measured identical for the Vanguard (the roll
#   rate agrees to the truth record's float32; the commands by 6.3e-8 rad at most) and 6e-8
#   apart for KSP; the margin is for the program's stale-sensor timer, which runs on the wall
#   clock and on a loaded machine may now and then answer a period with the held command first;
# - real time: the 4 s KSP flight of the default suite within 10 % of the in-process flight
#   (measured 0.0576 against 0.0574 rad/s: the calm PI hardly feels that in real time the
#   command reaches the plant a period later; the Python loop's own real-time flight over Zenoh
#   is no steadier a reference, it gave 0.0746 on a machine at load 9); the whole Vanguard
#   flight (slow) within 25 % of the Python loop's over Zenoh in real time, as
#   tests/test_hil.py holds the serial line: it limit-cycles between its fin stops while
#   dynamic pressure is high at about twice the lockstep RMS, and two real-time runs agree in
#   size, not step by step.
RMS_LOCKSTEP = 0.01
RMS_REALTIME_KSP = 0.10
RMS_REALTIME = 0.25


@pytest.fixture(scope="module")
def program() -> Path:
    if c_law.compiler() is None:
        pytest.skip("no C compiler: set CC or install cc to build flightsw/c")
    c_law.build()
    return c_law.PROGRAM


def _truth(path: Path) -> list[dict]:
    return sorted((json.loads(d) for _, d in read_messages(path)[c.KEY_TRUTH]),
                  key=lambda r: r["seq"])


def _rms(path: Path, until_s: float | None = None) -> float:
    """RMS roll rate of a log's truth records, or of those at or before ``until_s``: a
    lockstep flight's first records are the same flight's with ``--max-time until_s``, value
    for value (in-process lockstep is deterministic)."""
    rows = _truth(path)
    if until_s is not None:
        rows = [r for r in rows if r["t_ns"] <= round(until_s * 1e9)]
    p = np.array([r["roll_rate_rad_s"] for r in rows])
    return float(np.sqrt(np.mean(p ** 2)))


def _report(path: Path, key: str) -> c.NodeReport:
    (_, raw), = read_messages(path)[key]
    return c.NodeReport.decode(raw)


def _fly(out: Path, *args: str, ok: bool = True):
    proc = arc_sitl("run", "--out", str(out), "--no-plot", *args, timeout=300)
    if ok:
        assert proc.returncode == 0, proc.stderr
        return proc, json.loads((out / "summary.json").read_text())
    return proc, None


@pytest.fixture(scope="module")
def python_flight(tmp_path_factory):
    """The Python loop's flights, in-process (lockstep) or over Zenoh in real time
    (``--mode realtime`` among the flags), each flown once: flags -> log."""
    flights = {}

    def fly(scenario: str, *extra: str) -> Path:
        key = (scenario, *extra)
        if key not in flights:
            out = tmp_path_factory.mktemp(f"python-{scenario}")
            how = () if "realtime" in extra else ("--in-process",)
            fixed = ("--controller", "pi-vanguard") if scenario == "vanguard" else ()
            _fly(out, *how, "--scenario", scenario, *fixed, *extra)  # the C program's gains
            flights[key] = out / "flight.mcap"
        return flights[key]

    return fly


def _lockstep_margin(own_timer_steps: int) -> float:
    """How close a lockstep flight of the C program is to the Python loop's. Lockstep waits
    for every answer, but the program's stale-sensor timer runs on its wall clock: on a
    machine loaded enough that a sample comes 1.5 periods late by that clock, the timer flies
    steps of its own (and after three, its failsafe), which the Python loop never does. Their
    commands are counted and never applied, but the law's state has moved: the flight then
    agrees in size, as a real-time one does, not to 1 %."""
    return RMS_LOCKSTEP if own_timer_steps == 0 else RMS_REALTIME


def _c_command(program: Path, scenario: str) -> str:
    return f"{program} {{url}}" + (f" {KSP_FLAGS}" if scenario == "ksp" else "")


@pytest.mark.parametrize("scenario, line", [("vanguard", "udpin:127.0.0.1:0"),
                                            ("ksp", "tcpin:127.0.0.1:0")])
def test_the_c_program_flies_the_whole_flight_in_lockstep_every_sample_answered(
        tmp_path, program, python_flight, scenario, line):
    _, s = _fly(tmp_path, "--scenario", scenario, "--hil", line, "--fsw-exec",
                _c_command(program, scenario))
    log = tmp_path / "flight.mcap"
    reference = python_flight(scenario)
    h = s["hil"]
    assert s["mode"] == "lockstep hil" and s["end_reason"] == "apogee"
    assert set(s["processes"]) == {c.NODE_PLANT, c.NODE_BRIDGE, "fsw-exec"}
    assert s["processes"]["fsw-exec"] == {"pid": s["processes"]["fsw-exec"]["pid"],
                                          "exit_code": 0, "stopped": False}
    assert c.KEY_FSW_CONTROL not in read_messages(log)  # only the line flew
    plant = _report(log, c.KEY_PLANT_REPORT)
    steps = len(_truth(reference)) - 1  # the Python flight's control periods, to apogee
    assert h["samples_sent"] == h["commands"] == plant.counters["answers"] == steps
    assert h["dropped_missing_commands"] == 0 and h["heartbeat_losses"] == 0
    # what the program counted: every sample, and its timer's periods on a loaded machine,
    # whose commands named periods not sent yet (dropped) or were answered again at once
    assert h["peer_samples"] == steps
    timer = h["peer_steps"] - steps
    assert h["unmatched_commands"] + h["duplicate_commands"] == timer
    fsw = json.loads((tmp_path / "fsw-exec.log").read_text().splitlines()[-2])
    assert fsw["reason"] == "flight_over" and fsw["counters"]["steps"] >= steps
    assert fsw["counters"]["timer_steps"] == timer
    assert _rms(log) == pytest.approx(_rms(reference), rel=_lockstep_margin(timer))


@pytest.mark.parametrize("kind, peer", [("udpout", "c"), ("tcp", "peer")])
def test_each_line_kind_carries_the_flight(tmp_path, program, kind, peer):
    """The program listening, where the whole flights above have the bridge listen (udpin,
    tcpin): on udpout the bridge's own heartbeat tells it where to answer; on tcp the bridge
    connects, and connects again until it can (arc-fsw-c does not listen on TCP, so the
    scripted peer does, on pymavlink's tcpin)."""
    port = 0 if kind in ("udpin", "tcpin") else own_ports(1)[0]
    command = _c_command(program, "ksp") if peer == "c" else PEER
    _, s = _fly(tmp_path, "--scenario", "ksp", "--max-time", "1", "--hil",
                f"{kind}:127.0.0.1:{port}", "--fsw-exec", command)
    h = s["hil"]
    assert h["samples_sent"] == h["commands"] == h["peer_samples"] == 100
    assert h["dropped_missing_commands"] == 0 and h["heartbeats"] >= 1
    assert s["processes"]["fsw-exec"]["exit_code"] == 0
    assert h.get("connections", 1) == 1


def test_the_c_program_flies_in_real_time(tmp_path, program, python_flight):
    _, s = _fly(tmp_path, "--scenario", "ksp", "--mode", "realtime", "--max-time", "4",
                "--hil", "udpin:127.0.0.1:0", "--fsw-exec", _c_command(program, "ksp"))
    h = s["hil"]
    assert s["mode"] == "realtime hil" and s["end_reason"] == "max_time"
    assert h["samples_sent"] == h["commands"] == 400 and h["dropped_missing_commands"] == 0
    assert 0 < h["latency_median_s"] < 0.01  # most answers inside the period
    assert h["latency_median_s"] <= h["latency_p99_s"] <= h["latency_max_s"]
    reference = python_flight("ksp")  # the whole lockstep flight, its first 4 s
    assert _rms(tmp_path / "flight.mcap") == pytest.approx(_rms(reference, until_s=4),
                                                            rel=RMS_REALTIME_KSP)


@pytest.mark.slow
def test_the_c_program_flies_the_whole_default_flight_in_real_time(tmp_path, program,
                                                                   python_flight):
    _, s = _fly(tmp_path, "--mode", "realtime", "--hil", "udpin:127.0.0.1:0", "--fsw-exec",
                _c_command(program, "vanguard"))
    h = s["hil"]
    assert s["end_reason"] == "apogee" and s["final_abs_roll_rate_rad_s"] < 0.05
    assert h["dropped_missing_commands"] == 0
    rms = _rms(tmp_path / "flight.mcap")
    ref = _rms(python_flight("vanguard", "--mode", "realtime"))
    print(json.dumps({"rms_c_realtime": rms, "rms_python": ref, "hil": h}))
    assert rms == pytest.approx(ref, rel=RMS_REALTIME)


def test_a_sample_lost_in_lockstep_is_answered_by_the_programs_stale_timer(
        tmp_path, program, python_flight):
    """imu:drop for 5 periods: the plant waits for each lost period's answer, which the C
    program's timer gives (held twice, then its failsafe), as the Python loop's ticks do."""
    fault = ("--fault", "imu:drop@1+0.05", "--max-time", "3")
    _, s = _fly(tmp_path, "--scenario", "ksp", *fault, "--hil", "udpin:127.0.0.1:0",
                "--fsw-exec", _c_command(program, "ksp"))
    h = s["hil"]
    assert h["timer_periods"] == 5 and h["samples_sent"] == 295
    assert h["commands"] == 300 and h["dropped_missing_commands"] == 0
    assert _report(tmp_path / "flight.mcap", c.KEY_PLANT_REPORT).counters["answers"] == 300
    fsw = json.loads((tmp_path / "fsw-exec.log").read_text().splitlines()[-2])
    own = fsw["counters"]["timer_steps"] - 5  # beyond the five lost periods'
    assert own >= 0 and fsw["counters"]["failsafes"] >= 1
    reference = python_flight("ksp", *fault)
    if own == 0:  # the timer flew the lost periods only: the Python loop's ticks, step by step
        assert fsw["counters"]["failsafes"] == 1
        fins = {r["t_ns"]: r["fin_cmd_rad"] for r in _truth(tmp_path / "flight.mcap")}
        ref_fins = {r["t_ns"]: r["fin_cmd_rad"] for r in _truth(reference)}
        for t_ns in range(1_000_000_000, 1_060_000_000, 10_000_000):  # held, held, neutral
            assert fins[t_ns] == pytest.approx(ref_fins[t_ns], abs=1e-6), t_ns
    assert _rms(tmp_path / "flight.mcap") == pytest.approx(_rms(reference),
                                                           rel=_lockstep_margin(own))


def test_a_timer_answer_quicker_than_its_tick_is_kept_for_it():
    """A lost period's answer comes from the flight computer's wall-clock timer and may reach
    the bridge before the plant's tick does: it is kept, and published when the tick comes;
    one for a period whose sample then comes is the timer's, unmatched, never published, as
    is one far ahead of any period."""
    import socket
    import time

    from bridge.hil import HilLink
    from bridge.wire import scenario as scn
    from bridge.wire.mavlink import Encoder
    from plant_server.vehicles.rocket import ImuSample

    published: list[int] = []
    hil = HilLink("udpin:127.0.0.1:0", scn.load("ksp"), 3.0,
                  lambda payload, t_ns: published.append(t_ns))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fc, sent = Encoder(), 0  # the flight computer, system 1 component 1

    def answer(t_ms: int) -> None:
        nonlocal sent
        peer.sendto(fc.fin_command(t_ms * 1000, [0.1, 0.1], 0.2), ("127.0.0.1",
                                                                    hil.line.spec.port))
        sent += 2  # ACTUATOR_OUTPUT_STATUS and SERVO_OUTPUT_RAW
        deadline = time.monotonic() + 10.0
        while hil.drop_counts().received < sent:  # until the bridge has read them
            assert time.monotonic() < deadline, "the bridge did not read the answer"
            time.sleep(0.002)

    def sample(t_ms: int) -> None:
        hil.send_sample(ImuSample(seq=t_ms // 10, t_ns=t_ms * 1_000_000, gyro=(0.0,) * 3,
                                  accel=(9.8, 0.0, 0.0), baro_alt_m=0.0,
                                  diff_pressure_pa=0.0))

    try:
        sample(0)
        answer(0)
        answer(10)  # the timer, for the lost period at 10 ms, before its tick
        assert published == [0]
        hil.expect(10_000_000)
        assert published == [0, 10_000_000]
        answer(20)  # the timer again: but the sample of 20 ms comes after all
        sample(20)
        answer(20)  # and its own answer
        answer(999_000)  # no period near it
        answer(30)  # the timer names the period ahead twice (a late sample came between)
        answer(30)
        sample(30)  # both were the timer's
        answer(30)
        assert published == [0, 10_000_000, 20_000_000, 30_000_000]
        counters, _ = hil.report()
        assert counters["hil_commands"] == 4 and counters["hil_unmatched_commands"] == 4
        assert counters["hil_timer_periods"] == 1 and counters["dropped_hil_missing_commands"] == 0
    finally:
        peer.close()
        hil.close()


def test_the_c_programs_defaults_are_the_thesis_fixed_gains(program):
    import re
    import subprocess

    proc = arc_sitl("run", "--print-gains", "--json", "--controller", "pi-vanguard")
    assert proc.returncode == 0, proc.stderr
    g = json.loads(proc.stdout)
    assert g["scenario"] == "vanguard" and g["controller"] == "pi-vanguard"
    usage = subprocess.run([str(program), "--help"], capture_output=True, text=True).stdout
    defaults = {m[0]: m[1] for m in re.findall(r"(--[\w-]+) .*\(default ([^)]+)\)", usage)}
    gains = re.search(r"--kp X, --ki X, --kd X .*?\(default ([^)]+)\)", usage, re.DOTALL)
    kp, ki, kd = (float(x) for x in gains[1].split(", "))
    p, cfg = g["parameters"], g["configuration"]
    assert (kp, ki, kd) == (p["RR_KP"], p["RR_KI"], p["RR_KD"])
    assert float(defaults["--tf"]) == p["RR_TF"]
    assert float(defaults["--limit-deg"]) == p["RR_OUT_LIM_DEG"]
    assert float(defaults["--reference"]) == p["RR_REF_RAD_S"]
    assert float(defaults["--stale-periods"]) == p["RR_STALE_PER"]
    assert float(defaults["--max-rate"]) == p["RR_MAX_RAD_S"]
    assert float(defaults["--slew-deg-s"]) == p["RR_SLEW_DEG_S"]
    assert float(defaults["--sign"]) == cfg["sign"]
    assert defaults["--anti-windup"] == cfg["limits.anti_windup"]
    assert float(defaults["--unit-deg"].split(":")[0]) == pytest.approx(
        np.degrees(cfg["output_scale_rad"]), abs=1e-4)
    assert 1e9 / float(defaults["--rate-hz"]) == cfg["control_period_ns"]
    text = arc_sitl("run", "--print-gains", "--scenario", "ksp").stdout
    assert "RR_KP            1.11" in text and "output_scale_rad = 0.1745329252" in text


# --- a flight software that misbehaves -------------------------------------------------------

FIVE = float(np.float32(np.radians(5.0)))


def _fins(log: Path, a: float, b: float) -> set[float]:
    return {r["fin_cmd_rad"] for r in _truth(log) if a <= r["t_ns"] * 1e-9 < b}


def test_a_flight_software_that_hangs_is_failsafed_and_the_flight_flies_to_its_end(tmp_path):
    """It answers 50 samples and stops dead (SIGSTOP): in lockstep the plant waits, the
    bridge's heartbeat watch puts the fins to neutral and answers every period from then on,
    the flight ends as it would, and the stopped program is killed at the end."""
    _, s = _fly(tmp_path, "--scenario", "ksp", "--max-time", "2", "--hil",
                "udpin:127.0.0.1:0", "--hil-heartbeat-timeout", "1.5", "--fsw-exec",
                f"{PEER} --hang-after 50")
    h = s["hil"]
    assert s["end_reason"] == "max_time" and s["processes"]["fsw-exec"]["stopped"]
    assert [e["kind"] for e in s["link_events"]] == ["heartbeat_lost"]
    assert s["link_events"][0]["t_s"] == pytest.approx(0.50, abs=0.011)  # the sample waited
    assert h["heartbeat_losses"] == 1 and h["commands"] == 50
    assert h["dropped_missing_commands"] == 150 and h["neutral_commands"] == 150
    log = tmp_path / "flight.mcap"
    assert _report(log, c.KEY_PLANT_REPORT).counters["answers"] == 200
    assert _fins(log, 0.01, 0.5) == {FIVE} and _fins(log, 0.51, 2.0) == {0.0}


def test_a_flight_software_that_falls_silent_ends_the_run_with_the_answer_timeout(tmp_path):
    """Its heartbeat goes on, its answers stop: lockstep waits answer_timeout_s for the
    answer and ends the run with the plant's error."""
    proc, _ = _fly(tmp_path, "--scenario", "ksp", "--max-time", "2", "--set",
                   "timing.answer_timeout_s=1.0", "--hil", "udpin:127.0.0.1:0",
                   "--fsw-exec", f"{PEER} --mute-after 50", ok=False)
    assert proc.returncode == 1
    assert "plant-server exited with code 1: plant-server: error: no fin command within " \
           "1 s (answer_timeout_s) at 0.50 s simulated" in proc.stderr
    bridge = _report(tmp_path / "flight.mcap", c.KEY_BRIDGE_REPORT).counters
    assert bridge["hil_commands"] == 50 and bridge["dropped_hil_missing_commands"] == 1
    assert bridge["hil_heartbeat_losses"] == 0


def test_late_answers_are_waited_for_in_lockstep(tmp_path):
    _, s = _fly(tmp_path, "--scenario", "ksp", "--max-time", "1", "--hil",
                "udpin:127.0.0.1:0", "--fsw-exec", f"{PEER} --late 0.02")
    h = s["hil"]
    assert h["commands"] == h["samples_sent"] == 100 and h["dropped_missing_commands"] == 0
    assert h["latency_median_s"] >= 0.02 and h["late_commands"] == 0
    assert s["wall_time_s"] >= 100 * 0.02  # the plant waited for each
    assert _fins(tmp_path / "flight.mcap", 0.01, 1.0) == {FIVE}


def test_late_answers_in_real_time_are_counted_and_miss_their_period(tmp_path):
    _, s = _fly(tmp_path, "--scenario", "ksp", "--max-time", "2", "--mode", "realtime",
                "--hil", "udpin:127.0.0.1:0", "--fsw-exec", f"{PEER} --late 0.025")
    h = s["hil"]
    assert h["commands"] == h["samples_sent"] == 200 and h["dropped_missing_commands"] == 0
    assert h["latency_median_s"] >= 0.025
    assert h["late_commands"] >= 0.95 * h["commands"]
    log = tmp_path / "flight.mcap"
    assert _fins(log, 0.0, 0.02) == {0.0}  # the first answer is 25 ms of wall time away
    assert _fins(log, 0.1, 2.0) == {FIVE}


@pytest.mark.parametrize("line", ["udpin:127.0.0.1:0", "tcpin:127.0.0.1:0"])
def test_garbage_is_counted_and_dropped_and_garbage_alone_is_a_lost_heartbeat(tmp_path, line):
    """With each of its first 50 answers: garbage bytes, the answer with a broken CRC, one
    from another system, one for a sample never sent; then garbage only."""
    _, s = _fly(tmp_path, "--scenario", "ksp", "--max-time", "2", "--hil", line,
                "--hil-heartbeat-timeout", "1.5", "--fsw-exec",
                f"{PEER} --garbage --garbage-only-after 50")
    h = s["hil"]
    assert h["commands"] == 50 and h["unmatched_commands"] == 50
    assert h["dropped_bad_crc"] == 50 and h["dropped_wrong_source"] == 50
    assert h["dropped_garbage_runs"] >= 50 and h["garbage_bytes"] > 0
    assert h["heartbeat_losses"] == 1 and h["dropped_missing_commands"] == 150
    assert s["end_reason"] == "max_time" and h["peer_samples"] == 200
    if line.startswith("udp"):  # each datagram is parsed whole: the garbage-only ones end
        assert h["dropped_truncated"] >= 150  # in a cut frame, not in the next datagram
    log = tmp_path / "flight.mcap"
    assert _fins(log, 0.01, 0.5) == {FIVE} and _fins(log, 0.51, 2.0) == {0.0}


# --- the command line ----------------------------------------------------------------------


def test_a_flight_software_that_fails_at_once_ends_the_run_with_its_last_line(tmp_path,
                                                                              program):
    proc, _ = _fly(tmp_path, "--hil", "udpin:127.0.0.1:0", "--fsw-exec",
                   f"{program} {{url}} --kp fast", ok=False)
    assert proc.returncode == 1
    assert "arc-sitl: fsw-exec exited with code 2: arc-fsw-c: --kp: expected a number" \
        in proc.stderr
    assert "--kp: expected a number" in (tmp_path / "fsw-exec.log").read_text()
    from bridge import logs

    assert logs.read(tmp_path / "flight.mcap").complete  # the bridge, stopped, closed it


@pytest.mark.parametrize("args, message", [
    (["--fsw-exec", "x {url}"], "--fsw-exec starts the flight computer of a --hil line"),
    (["--hil", "/dev/ttyUSB0", "--fsw-exec", "x {url}"],
     "the other end of the serial line /dev/ttyUSB0 is the cable's"),
    (["--hil", "udpin:127.0.0.1:0", "--fsw-exec", "x 'y"], "No closing quotation"),
    (["--hil", "udpin:127.0.0.1:0", "--fsw-exec", " "], "--fsw-exec: the command is empty"),
    (["--hil", "tcp:127.0.0.1:0"], "tcp goes to a flight software that listens"),
    (["--hil", "udpin:127.0.0.1:port"], "expected udpin:HOST:PORT, the port a number"),
    (["--hil", "udpin:127.0.0.1:0", "--in-process"], "not --in-process"),
    (["--hil", "udpin:127.0.0.1:0", "--fsw-exec", "/nonexistent/fsw {url}"],
     "--fsw-exec: cannot start /nonexistent/fsw: No such file or directory"),
])
def test_a_run_that_cannot_fly_is_refused_by_name(tmp_path, args, message):
    proc, _ = _fly(tmp_path, "--max-time", "1", *args, ok=False)
    assert proc.returncode == 1 and message in proc.stderr, proc.stderr


def test_a_line_that_cannot_be_opened_ends_the_run_naming_it(tmp_path):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        proc, _ = _fly(tmp_path, "--max-time", "1", "--hil", f"udpin:127.0.0.1:{port}",
                       "--fsw-exec", f"{PEER}", ok=False)
    assert proc.returncode == 1
    assert f"arc-bridge exited with code 2: arc-bridge: cannot listen on udpin:127.0.0.1:{port}" \
        in proc.stderr and "in use" in proc.stderr


def test_link_strings_are_pymavlinks():
    from bridge.tools.fsw_exec import command
    from bridge.tools.launcher import default_mode
    from bridge.wire.hil_protocol import HilError, parse_link

    assert parse_link("udp:0.0.0.0:14560").peer().url == "udpout:127.0.0.1:14560"
    assert parse_link("tcpin:[::1]:4560").peer().url == "tcp:[::1]:4560"
    assert parse_link("udpout:10.0.0.2:14560").peer().url == "udpin:10.0.0.2:14560"
    assert parse_link("/dev/ttyUSB0:921600") == ("serial", "/dev/ttyUSB0", 921600, "", 0)
    with pytest.raises(HilError, match="the port a number"):
        parse_link("tcp:host")
    assert [default_mode(x) for x in (None, "/dev/pts/3", "udpin:127.0.0.1:0")] == \
        ["lockstep", "realtime", "lockstep"]
    assert command("fsw {url} --port={port} '{host} x'", "udpin:0.0.0.0:0",
                   "udpin:0.0.0.0:5000") == \
        ["fsw", "udpout:127.0.0.1:5000", "--port=5000", "127.0.0.1 x"]
