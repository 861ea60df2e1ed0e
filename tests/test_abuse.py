"""The stack under abuse, with real processes, real Zenoh sessions and real logs: a peer that
publishes garbage on every key of the contract, a process stopped dead for two seconds, each
process killed in turn, and a recorder whose disk fills mid-flight. Each ends the way the docs
(docs/hostile-input-and-signing.md) say, whatever the machine's speed: counts that add up,
nothing invalid used or recorded, a named error and a log that reads."""

from __future__ import annotations

import json
import math
import os
import re
import resource
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec
import pytest
import zenoh

from bridge.tools.bench import pids_with, wait_for_flight_time
from bridge.tools.launcher import GRACE_S, RunOptions, run
from bridge.tools.summary import FlightLog, summarize
from bridge.wire import contract as c
from bridge.wire import scenario as scn
from bridge.wire.ingress import Decoder
from bridge.wire.mavlink import Encoder, frame_size, mavlink2
from bridge.wire.screen import rejected_of, whole_frames
from bridge.wire.zenoh_link import Node, tcp

from sitl_helpers import (
    ROOT,
    fin_commands,
    free_port_pair,
    own_ports,
    read_messages,
    recv_within,
    start_flight,
)

pytestmark = pytest.mark.integration

INTRUDER = "intruder"  # the garbage peer's node name
BOGUS_SENSOR_KEY = f"{c.KEY_SENSOR_PREFIX}/bogus"  # under the flight software's subscription


def _example(cls) -> msgspec.Struct:
    """A valid message of ``cls``: every field zero, empty or false."""
    def zero(t):
        info = msgspec.inspect.type_info(t) if not isinstance(t, msgspec.inspect.Type) else t
        if isinstance(info, msgspec.inspect.Metadata):
            info = info.type
        if isinstance(info, msgspec.inspect.TupleType):
            return [zero(x) for x in info.item_types]
        return {msgspec.inspect.IntType: 0, msgspec.inspect.FloatType: 0.0,
                msgspec.inspect.StrType: "", msgspec.inspect.BoolType: False,
                msgspec.inspect.DictType: {}}[type(info)]
    return msgspec.convert({f.name: zero(f.type) for f in msgspec.structs.fields(cls)}, cls)


def _json_garbage(cls) -> list[tuple[str, bytes, bytes | None]]:
    """(what, payload, attachment) of messages of ``cls``'s key that are not of its form."""
    valid = _example(cls)
    names = [f.name for f in msgspec.structs.fields(cls)]
    good = c.stamp(0, 0)
    return [
        ("truncated JSON", valid.encode()[:-3], good),
        ("not JSON", b"\xff\xfe garbage \x00", good),
        ("wrong field types", json.dumps({n: "x" for n in names}).encode(), good),
        ("NaN literals", json.dumps({n: math.nan for n in names}).encode(), good),
        ("a field missing", json.dumps(dict(list(msgspec.to_builtins(valid).items())[1:]))
         .encode(), good),
        ("huge arrays", json.dumps({n: [0.0] * 5_000 for n in names}).encode(), good),
        ("an array, not an object", json.dumps([0] * 20_000).encode(), good),
        ("no attachment", valid.encode(), None),
        ("a 3-byte attachment", valid.encode(), b"abc"),
        ("a 17-byte attachment", valid.encode(), good + b"\x00"),
    ]


def _mavlink_garbage() -> list[tuple[str, bytes, bytes | None]]:
    enc = Encoder(system_id=1)
    command = enc.actuator_command(0, [0.1, -0.1], [0.3, 0.3])
    first = command[:frame_size(command)]  # the fin command alone
    nan = enc.encode(mavlink2.MAVLink_actuator_output_status_message(
        0, 0b11, [math.nan, math.nan] + [0.0] * 30))
    unknown = bytearray(first)
    unknown[7:10] = (0xFF, 0xFF, 0x00)  # a message id the dialect does not have
    heartbeat = enc.heartbeat(mav_type=mavlink2.MAV_TYPE_ROCKET)
    good = c.stamp(0, 0)
    return [
        ("not MAVLink", b"\x00not a frame at all" * 4, good),
        ("a frame cut short", first[:-4], good),
        ("a bad CRC", first[:-1] + bytes([first[-1] ^ 0xFF]), good),
        ("an unknown message id", bytes(unknown), good),
        ("NaN fin commands", nan, good),
        ("a frame and garbage", heartbeat + b"\x00trailing", good),
        ("64 kB of garbage", b"\x01" * (1 << 16), good),
        ("no attachment", heartbeat, None),
        ("a 3-byte attachment", heartbeat, b"abc"),
    ]


def _garbage(sc) -> dict[str, list[tuple[str, bytes, bytes | None]]]:
    """key -> the garbage published on it: every JSON key of the flight's contract, every raw
    MAVLink key, and a key of no contract under the flight software's subscription."""
    topics = c.topics(sc)
    out = {key: _json_garbage(cls) for key, cls in topics.json.items()}
    for key in c.RAW_MAVLINK_TOPICS:
        out[key] = _mavlink_garbage()
    out[BOGUS_SENSOR_KEY] = [("a valid sample on a key of no contract",
                              _example(topics.sample).encode(), c.stamp(0, 0))]
    return out


def _read_by(sc) -> dict[str, set[str]]:
    """node -> the keys it subscribes to, of those the garbage goes to."""
    topics = c.topics(sc)
    return {c.NODE_PLANT: {c.KEY_FSW_MAVLINK},
            c.NODE_FSW: {topics.sample_key, c.KEY_TICK, BOGUS_SENSOR_KEY, c.KEY_PLANT_REPORT,
                         c.KEY_GCS_MAVLINK}}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The same one-second flight with nobody in the way (in one process: the same values)."""
    _, out = run(RunOptions(in_process=True, max_time=1.0, plot=False,
                            out=tmp_path_factory.mktemp("reference")))
    return out / "flight.mcap"


def test_garbage_on_every_key_is_counted_by_key_and_never_used(tmp_path, reference):
    """A peer on an unsecured flight publishes, on every key each process reads, messages
    that are not of the contract's form, then declares itself; each process waits for that
    token before it joins the flight (it comes on the same link as the garbage, after it), so
    the garbage is in every inbox before the first sample and the counts are exact. Every
    process that reads a key counts each of them under that key and drops it; the flight is
    the undisturbed one, value for value; the log holds only the flight's own messages."""
    sc = scn.with_overrides(scn.load("vanguard"), max_time_s=1.0)
    garbage = _garbage(sc)
    port = free_port_pair()
    (own,) = own_ports(1)
    out = tmp_path / "flight"
    opts = RunOptions(max_time=1.0, plot=False, out=out, port=port,
                      extra={c.NODE_PLANT: ["--wait-for", INTRUDER],
                             c.NODE_FSW: ["--wait-for", INTRUDER],
                             c.NODE_BRIDGE: ["--connect", tcp(own), "--wait-for", INTRUDER]})
    result: dict = {}

    def fly() -> None:
        try:
            result["summary"] = run(opts)[0]
        except Exception as exc:  # the assertion below shows it
            result["error"] = exc

    flight = threading.Thread(target=fly)
    flight.start()
    readers = _read_by(sc)
    readers[c.NODE_BRIDGE] = set(garbage)
    peers: dict[str, Node] = {}
    try:
        # one session per reader, linked to it alone: a publisher's matching status then says
        # that this reader's subscription has arrived, so nothing is sent before it can land
        peers[c.NODE_PLANT] = Node(INTRUDER, connect=[tcp(port)])
        peers[c.NODE_FSW] = Node(INTRUDER, connect=[tcp(port + 1)])
        peers[c.NODE_BRIDGE] = Node(INTRUDER, listen=[tcp(own)])
        reports = peers[c.NODE_PLANT].inbox(c.KEY_PLANT_REPORT)
        for node, keys in readers.items():
            session = peers[node].session
            for key in sorted(keys):
                pub = session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK)  # none lost here
                deadline = time.monotonic() + 60
                while not pub.matching_status.matching:
                    assert time.monotonic() < deadline, f"{node} never subscribed to {key}"
                    time.sleep(0.01)
                for _, payload, attachment in garbage[key]:
                    pub.put(payload, attachment=attachment)
            peers[node].announce()  # now this reader may join the flight
        recv_within(reports, timeout_s=120, what="plant report")
    finally:
        for peer in peers.values():
            peer.close()
        flight.join(timeout=120)
    assert "error" not in result, result.get("error")
    s = result["summary"]
    assert s["end_reason"] == "max_time"
    assert all(p["exit_code"] == 0 for p in s["processes"].values())

    mcap = out / "flight.mcap"
    log = FlightLog(mcap)
    sent = {key: len(items) for key, items in garbage.items()}
    expected = {c.NODE_BRIDGE: sent,
                **{node: {k: sent[k] for k in keys} for node, keys in _read_by(sc).items()}}
    key_of = {c.NODE_PLANT: c.KEY_PLANT_REPORT, c.NODE_FSW: c.KEY_FSW_REPORT,
              c.NODE_BRIDGE: c.KEY_BRIDGE_REPORT}
    for node, want in expected.items():
        counters = log.report(key_of[node]).counters
        assert rejected_of(counters) == want, node
    assert s["rejected"] == expected
    fsw = log.report(c.KEY_FSW_REPORT).counters
    on_sensors = sum(n for k, n in sent.items() if k.startswith(c.KEY_SENSOR_PREFIX + "/"))
    assert fsw["dropped_bad_samples"] == on_sensors
    assert fsw["samples"] == 100 and fsw["dropped_lost_samples"] == 0
    assert s["drops"]["arc-bridge.dropped_bad_messages"] == sum(sent.values())

    # The flight is the one nobody disturbed, and its log holds nothing else.
    assert fin_commands(mcap) == fin_commands(reference)
    msgs = read_messages(mcap)
    ref = read_messages(reference)
    assert [d for _, d in msgs[c.KEY_TRUTH]] == [d for _, d in ref[c.KEY_TRUTH]]
    sample_key = c.topics(sc).sample_key
    assert [d for _, d in msgs[sample_key]] == [d for _, d in ref[sample_key]]
    logged = {k for k in msgs if k.startswith("arc/")}
    assert logged == {sample_key, c.KEY_TRUTH, c.KEY_FSW_CONTROL,
                      c.KEY_FSW_MAVLINK, c.KEY_PLANT_REPORT, c.KEY_FSW_REPORT,
                      c.KEY_BRIDGE_REPORT}
    assert len(msgs[c.KEY_FSW_MAVLINK]) == 100
    assert all(whole_frames(d) for _, d in msgs[c.KEY_FSW_MAVLINK])
    assert len(msgs[c.KEY_PLANT_REPORT]) == len(msgs[c.KEY_FSW_REPORT]) == 1


# --- a process killed, a disk that fills ---------------------------------------------------------

VICTIM_NEEDLES = {c.NODE_PLANT: "plant_server.node", c.NODE_FSW: "flightsw.node",
                  c.NODE_BRIDGE: "bridge.node"}
STOP_BOUND_S = 10.0  # the others must have stopped this soon after the death was seen


def _pid_of(node: str, port: int, flight: subprocess.Popen) -> int:
    """The pid of a node of the flight on ``port``, once it is up (every node's command line
    names the plant's endpoint)."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and flight.poll() is None:
        pids = pids_with(VICTIM_NEEDLES[node], f"127.0.0.1:{port}")
        if pids:
            return pids[0]
        time.sleep(0.05)
    pytest.fail(f"{node} never started: {flight.communicate()[1][-2000:]}")


@pytest.mark.parametrize("victim", [c.NODE_PLANT, c.NODE_FSW, c.NODE_BRIDGE])
def test_a_killed_process_is_named_the_others_stop_and_the_log_says_so(tmp_path, victim):
    port = free_port_pair()
    out = tmp_path / "run"
    flight = start_flight(port, out)  # real time, 30 s: the kill comes long before its end
    try:
        pid = _pid_of(victim, port, flight)
        wait_for_flight_time(port, seconds=1.0)
        os.kill(pid, signal.SIGKILL)
        killed = time.monotonic()
        _, err = flight.communicate(timeout=120)
        took = time.monotonic() - killed
    finally:
        if flight.poll() is None:
            flight.kill()
    assert flight.returncode == 1
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    m = re.fullmatch(rf"arc-sitl: {victim} exited with code -9 \(killed by SIGKILL\): the flight "
                     r"was cut short \(the others stopped (\d+\.\d) s later\)", lines[0])
    assert m, lines[0]
    # on their own: the launcher stops what is left only after its grace of GRACE_S
    assert float(m.group(1)) < GRACE_S, lines[0]
    assert took < STOP_BOUND_S + GRACE_S
    for node, needle in VICTIM_NEEDLES.items():
        assert not pids_with(needle, f"127.0.0.1:{port}"), f"{node} still running"
    # What was recorded reads back, and says the flight was cut short and by whom.
    s = summarize(out / "flight.mcap")
    assert 0.5 < s["sim_time_s"] < 30.0  # at least its last flush, every 0.25 s, before 1 s
    assert s["messages"][c.KEY_IMU] > 50
    if victim == c.NODE_BRIDGE:
        assert s["log_truncated"]
        assert s["end_reason"] == "error: the log was cut short (its recorder stopped " \
                                  "mid-flight)"
    else:
        assert not s["log_truncated"]
        assert s["end_reason"] == (f"error: {victim} went away" if victim == c.NODE_FSW else
                                   f"error: {victim} went away without its report")


def _mount_tmpfs(path: Path, size: int) -> bool:
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True)
    return r.returncode == 0


DISK_BYTES = 256 * 1024  # about three seconds of the default flight's log


@pytest.mark.parametrize("limit", ["tmpfs", "RLIMIT_FSIZE"])
def test_a_full_disk_ends_the_flight_with_a_clear_error_and_the_log_reads(tmp_path, limit):
    """The recorder's file cannot grow beyond ``DISK_BYTES`` mid-flight: on a tmpfs of that
    size (the log's path a link to it: the other files of the run stay on a disk with room),
    or, where no tmpfs can be mounted, with the file size limit of every process of the
    run."""
    out = tmp_path / "run"
    out.mkdir()
    preexec = None
    disk = tmp_path / "disk"
    if limit == "tmpfs":
        if not _mount_tmpfs(disk, DISK_BYTES):
            pytest.skip("cannot mount a tmpfs here (not root, or no CAP_SYS_ADMIN)")
        (out / "flight.mcap").symlink_to(disk / "flight.mcap")
    else:
        def preexec():
            resource.setrlimit(resource.RLIMIT_FSIZE, (DISK_BYTES, DISK_BYTES))
    try:
        r = subprocess.run([sys.executable, "-m", "bridge.tools.cli", "run", "--out", str(out),
                            "--no-plot", "--port", str(free_port_pair())], cwd=ROOT,
                           capture_output=True, text=True, timeout=300, preexec_fn=preexec,
                           stdin=subprocess.DEVNULL)
        assert r.returncode == 1
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1, r.stderr
        cause = ("its disk is full" if limit == "tmpfs" else
                 f"the file is at this process's size limit ({DISK_BYTES} bytes, RLIMIT_FSIZE)")
        assert lines[0].startswith("arc-sitl: arc-bridge exited with code 1: arc-bridge: cannot "
                                   f"write the log {out / 'flight.mcap'} any more: {cause}"), \
            lines[0]
        assert "it holds the flight up to its last complete chunk" in lines[0]
        s = summarize(out / "flight.mcap")
        assert s["log_truncated"]
        assert 0.5 < s["sim_time_s"] < 20.0  # mid-flight: the default flight lasts 24 s
        assert s["messages"][c.KEY_TRUTH] > 50
    finally:
        if limit == "tmpfs":
            subprocess.run(["umount", str(disk)], capture_output=True)


def test_a_log_cut_at_any_byte_reads_or_is_refused_by_name(tmp_path, reference):
    """Wherever a dead recorder or a full disk cut the file (inside a record's header, too),
    the reader gives what is complete or a LogError, never another exception."""
    from bridge import logs

    data = reference.read_bytes()
    cut = tmp_path / "cut.mcap"
    read = 0
    for n in range(0, len(data), max(1, len(data) // 500)):
        cut.write_bytes(data[:n])
        try:
            log = logs.read(cut)
        except logs.LogError:
            continue
        read += 1
        assert log.complete or log.problem
    assert read > 0


# --- a process stopped dead ----------------------------------------------------------------------

STALL_S = 2.0


def test_a_stalled_flight_software_fails_safe_resumes_and_the_summary_shows_it(tmp_path):
    """SIGSTOP the flight software for two seconds of a real-time flight, then SIGCONT: the
    plant keeps the wall clock's time all along; the loop, back, finds it missed more periods
    than its failsafe allows, puts the fins to neutral for a period and resumes from a fresh
    sample, both said in STATUSTEXT; the run ends as planned, the stall in its summary."""
    port = free_port_pair()
    out = tmp_path / "run"
    flight = start_flight(port, out, "--max-time", "8")
    try:
        pid = _pid_of(c.NODE_FSW, port, flight)
        wait_for_flight_time(port, seconds=2.0)
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(STALL_S)  # the length of the stall, not a wait for anything
        finally:
            os.kill(pid, signal.SIGCONT)
        _, err = flight.communicate(timeout=120)
    finally:
        if flight.poll() is None:
            flight.kill()
    assert flight.returncode == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["end_reason"] == "max_time" and s["sim_time_s"] == pytest.approx(8.0)
    assert s["loop_stalls"] >= 1 and s["loop_longest_stall_s"] >= STALL_S - 0.1
    assert s["missed_deadlines"] >= (STALL_S - 0.1) / 0.01

    msgs = read_messages(out / "flight.mcap")
    # The plant kept time: every truth record of the flight is there, at its 100 Hz.
    truth = sorted(json.loads(d)["seq"] for _, d in msgs[c.KEY_TRUTH])
    assert truth == list(range(truth[0], truth[0] + len(truth))) and len(truth) >= 800
    assert s["wall_time_s"] >= 0.95 * s["sim_time_s"]  # paced by the wall clock throughout
    # The loop: back, it said so, failed safe at once and resumed. (In the plant's time the
    # failsafe comes at the newest sample that had reached it, which may still be one from
    # before the stall: the samples queued in its socket meanwhile come in as it runs.)
    said = re.findall(r"flightsw: loop stalled (\d+\.\d+) s \(\d+ periods missed\) at "
                      r"(\d+\.\d+) s", (out / "flightsw.log").read_text())
    at = [float(t) for stall, t in said if float(stall) >= STALL_S - 0.1]
    assert len(at) == 1, said
    control = sorted((json.loads(d) for _, d in msgs[c.KEY_FSW_CONTROL]), key=lambda r: r["seq"])
    back = next(r for r in control if r["failsafe"] and r["t_ns"] == pytest.approx(at[0] * 1e9,
                                                                                    abs=5e6))
    assert back["output_rad"] == 0.0 and back["t_ns"] >= 1.5e9
    after = [r for r in control if r["seq"] > back["seq"]]
    assert any(not r["failsafe"] for r in after[:10])  # resumed within a few periods
    texts = [(t, m.severity, m.text) for t, d in msgs[c.KEY_FSW_MAVLINK]
             for m in Decoder().feed(d) if m.get_type() == "STATUSTEXT"]
    entered = [txt for t, sev, txt in texts
               if sev == mavlink2.MAV_SEVERITY_CRITICAL and t == back["t_ns"]]
    assert entered and entered[0].startswith("FAILSAFE")
    cleared = [t for t, sev, txt in texts if txt == "FAILSAFE cleared: control resumed"
               and t >= back["t_ns"]]
    assert cleared
    # The log replays as flown, the stall's periods included (they share the time of the
    # newest sample, which the plant's clock had reached): every step compared and equal, up
    # to the first one the log lost, if the burst after SIGCONT lost one (its publishers drop
    # rather than block).
    from bridge import replay

    assert len({(r["t_ns"], r["sample_seq"]) for r in control}) < len(control)
    rec = replay.read_flight(out / "flight.mcap")
    result = replay.verify(rec, replay.refly(rec))
    assert result.compared == len(control), replay.report(result)
    assert result.identical or (result.lost and result.agrees_up_to_the_loss), \
        replay.report(result)


# --- the screens themselves ------------------------------------------------------------------


def test_a_peer_inventing_keys_cannot_grow_a_report_without_bound():
    from bridge.wire.screen import MAX_KEYS, OTHER_KEYS, Rejections

    r = Rejections()
    for i in range(10 * MAX_KEYS):
        r(f"arc/invented/{i}")
    named = rejected_of(r.counters())
    assert len(named) == MAX_KEYS + 1 and named[OTHER_KEYS] == 9 * MAX_KEYS
    assert r.total == 10 * MAX_KEYS


def test_spread_keeps_three_digits_in_constant_memory():
    import random
    import statistics

    from bridge.wire.pacing import Spread

    rng = random.Random(7)
    values = [rng.expovariate(1 / 50e-6) for _ in range(20_000)] + [2.5]  # and one stall
    s = Spread()
    for v in values:
        s.add(v)
    values.sort()
    assert s.max == 2.5 and s.count == len(values)
    assert s.median == pytest.approx(statistics.median(values), rel=2e-3)
    assert s.p99 == pytest.approx(values[int(0.99 * (len(values) - 1))], rel=2e-3)
    assert s.mean == pytest.approx(statistics.fmean(values), rel=1e-12)
    summary = s.summary("work")
    assert summary == {"work_median_s": s.median, "work_p99_s": s.p99, "work_max_s": 2.5,
                       "work_mean_s": s.mean}
    assert Spread().summary("work") == {}


def test_cpu_meter_counts_every_thread_and_the_waits():
    """A loop's CPU is its process's, all threads (Zenoh's run beside the loop): work done
    on another thread counts, a sleep counts as a wait and costs next to nothing."""
    from bridge.wire.pacing import CpuMeter

    def burn(seconds):
        end = time.thread_time() + seconds
        while time.thread_time() < end:
            pass

    meter = CpuMeter()
    worker = threading.Thread(target=burn, args=(0.2,))
    worker.start()
    worker.join()
    burn(0.1)
    busy = meter.summary("loop")
    assert set(busy) == {"loop_cpu_s", "loop_waits", "loop_preempted"}
    assert busy["loop_cpu_s"] >= 0.3
    idle = CpuMeter()
    for _ in range(5):
        time.sleep(0.01)
    slept = idle.summary("loop")
    assert slept["loop_waits"] >= 5 and slept["loop_cpu_s"] < 0.05
