"""A ground station on the other end of a real UDP link: a pymavlink process that listens for
the vehicle, reads its telemetry, lists its parameters and changes a gain in flight, against a
real three-process real-time flight; then the log is read back and replayed."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from bridge.wire import contract as c

from sitl_helpers import ROOT, arc_sitl, own_ports, read_messages

pytestmark = pytest.mark.integration

NEW_KP = 3.0  # pi-ksp flies Kp 1.11

PEER = textwrap.dedent("""
    import json, os, select, socket, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(sys.argv[1], source_system=255, source_component=190)
    new_kp = float(sys.argv[2])
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
    print("ready", flush=True)
    mav = conn.mav
    t0 = None
    arrivals = {}          # "TYPE sys/comp" -> [wall times]
    last_seq, gaps = {}, {}
    params, answers, texts, acks, versions = {}, [], [], [], []
    state, flight_ms = "wait", 0
    next_hb = 0.0
    over = False  # told on stdin that the run has ended; then what is left is read
    while True:
        now = time.time()
        if t0 is not None and now >= next_hb and not over:  # a ground station beats too
            mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                               mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = now + 1.0
        if not over and select.select([sys.stdin], [], [], 0)[0]:
            sys.stdin.readline()
            over = True
        m = conn.recv_match(blocking=not over, timeout=0.1)
        # the gain is changed 2 s into the flight, by the flight's own clock
        if state == "listed" and flight_ms >= 2000:
            mav.param_set_send(1, 1, b"RR_KP", new_kp, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            state = "set"
        if m is None:
            if over:
                break
            continue
        if m.get_type() == "BAD_DATA":
            continue
        last = time.time()
        kind = m.get_type()
        if kind == "ATTITUDE":
            flight_ms = max(flight_ms, m.time_boot_ms)
        key = f"{kind} {m.get_srcSystem()}/{m.get_srcComponent()}"
        arrivals.setdefault(key, []).append(last - (t0 or last))
        src = (m.get_srcSystem(), m.get_srcComponent())
        seq = m.get_seq()
        if src in last_seq and (seq - last_seq[src] - 1) % 256:
            gaps[f"{src}"] = gaps.get(f"{src}", 0) + (seq - last_seq[src] - 1) % 256
        last_seq[src] = seq
        if t0 is None and kind == "HEARTBEAT" and src == (1, 1):
            t0 = time.time()
            mav.param_request_list_send(1, 1)
            state = "listing"
            # what ground stations ask an autopilot at connection, and a command it refuses
            mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                  mavutil.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                  0, 0, 0, 0, 0, 0)
            mav.command_long_send(1, 0, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                                  0, 0, 0, 0, 0, 0)
        if kind == "PARAM_VALUE":
            params[m.param_id] = [m.param_value, m.param_index, m.param_count, m.param_type]
            if state == "listing" and len(params) == m.param_count:
                mav.param_request_read_send(1, 1, b"RR_KI", -1)
                state = "listed"
            elif state in ("set", "refused") and m.param_id == "RR_KP":
                answers.append(m.param_value)
                if state == "set":  # now one the flight software must refuse
                    mav.param_set_send(1, 1, b"RR_KP", -1.0,
                                       mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
                    state = "refused"
                else:
                    state = "done"
        if kind == "STATUSTEXT":
            texts.append(m.text)
        if kind == "COMMAND_ACK":
            acks.append([m.command, m.result, m.target_system, m.target_component])
        if kind == "AUTOPILOT_VERSION":
            versions.append([m.get_srcSystem(), m.get_srcComponent(), m.capabilities])
    print(json.dumps({"arrivals": arrivals, "gaps": gaps, "params": params,
                      "answers": answers, "texts": texts, "state": state, "acks": acks,
                      "versions": versions}))
""")


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("gcs")
    (udp,) = own_ports(1)
    peer = subprocess.Popen([sys.executable, "-c", PEER, f"udpin:127.0.0.1:{udp}", str(NEW_KP)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert peer.stdout.readline().strip() == "ready"
    base = own_ports(1)[0]
    run = arc_sitl("run", "--scenario", "ksp", "--mode", "realtime", "--max-time", "5",
                   "--out", str(out), "--no-plot", "--port", str(base),
                   "--gcs", f"udpout:127.0.0.1:{udp}")
    seen = _told_the_run_is_over(peer)
    assert run.returncode == 0, run.stderr
    assert peer.returncode == 0
    return out, json.loads(seen), json.loads((out / "summary.json").read_text())


def _told_the_run_is_over(peer: subprocess.Popen) -> str:
    """Tell a peer the run has ended (what it sent is in the peer's socket by now) and take
    what it saw; a peer never decides by a silence that the flight is over."""
    try:
        seen, _ = peer.communicate("over\n", timeout=60)
    finally:
        if peer.poll() is None:
            peer.kill()
    return seen


def _slots(msgs: dict, topic: str, period_ns: int) -> int:
    """How many times, in the order the frames came (the log's), a ``topic`` frame falls in
    another period of the flight's clock than the one before it: the frames the thinning
    keeps. (The real-time loop stamps a period without a new sample ahead of the last one's
    time, and a late sample can then take its stamp back into a period already passed.)"""
    slots = [t // period_ns for t, _ in msgs[topic]]
    return sum(1 for i, slot in enumerate(slots) if i == 0 or slot != slots[i - 1])


def test_ground_station_gets_telemetry_at_ground_station_rates(session):
    """Thinned by the flight's clock: the ground station gets one frame of each kind per
    period of its rate, for every period in which the log has one (the log keeps every
    frame), and nothing is lost on loopback UDP. By the flight's clock, not by arrival times,
    which a loaded machine delays and bunches."""
    out, seen, _ = session
    a = seen["arrivals"]
    assert seen["params"] and seen["state"] == "done"
    msgs = read_messages(out / "flight.mcap")
    ms = 1_000_000
    assert len(a["ATTITUDE 1/1"]) == _slots(msgs, "mavlink/ATTITUDE", 40 * ms) > 0  # 25 Hz
    for kind in ("ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW"):  # 10 Hz
        assert len(a[f"{kind} 1/1"]) == _slots(msgs, f"mavlink/{kind}", 100 * ms) > 0
    assert len(a["HEARTBEAT 1/1"]) == _slots(msgs, "mavlink/HEARTBEAT", 1000 * ms) > 0
    # the bridge's own, once a second of flight, with the links' drop counts
    assert len(a["SYS_STATUS 1/240"]) == len(msgs["mavlink/bridge/SYS_STATUS"]) > 0
    assert len(a["HEARTBEAT 1/240"]) == len(msgs["mavlink/bridge/HEARTBEAT"])
    # the flight software's ATTITUDE goes out at 25 Hz by its flight time: thinning keeps all
    assert len(a["ATTITUDE 1/1"]) == len(msgs["mavlink/ATTITUDE"])
    assert seen["gaps"] == {}  # thinned, and renumbered: no false link loss


def test_parameters_are_listed_with_their_mavlink_names_and_indices(session):
    _, seen, _ = session
    params = seen["params"]
    names = {"RR_KP", "RR_KI", "RR_KD", "RR_TF", "RR_REF_RAD_S", "RR_OUT_LIM_DEG",
             "RR_SLEW_DEG_S", "RR_STALE_PER", "RR_MAX_RAD_S"}
    assert set(params) == names
    count = len(names)
    assert sorted(p[1] for p in params.values()) == list(range(count))
    assert all(p[2] == count and p[3] == 9 for p in params.values())  # 9: REAL32
    assert params["RR_KI"][0] == pytest.approx(0.666, rel=1e-6)
    assert params["RR_OUT_LIM_DEG"][0] == pytest.approx(10.0, rel=1e-6)


def test_param_set_is_answered_with_the_value_in_force(session):
    _, seen, _ = session
    ok, refused = seen["answers"]
    assert ok == NEW_KP
    assert refused == NEW_KP  # -1 is refused: the answer is the value still in force
    assert any("PARAM_SET refused" in t and "RR_KP" in t for t in seen["texts"])


def test_every_change_is_recorded_and_the_fin_command_does_not_jump(session):
    out, _, s = session
    msgs = read_messages(out / "flight.mcap")
    changes = [json.loads(d) for _, d in msgs[c.KEY_FSW_PARAM]]
    assert [(ch["name"], ch["accepted"]) for ch in changes] == [("RR_KP", True),
                                                               ("RR_KP", False)]
    ch = changes[0]
    assert ch["old"] == 1.11 and ch["new"] == NEW_KP and ch["source"] == "mavlink 255/190"
    assert changes[1]["new"] == NEW_KP and "outside" in changes[1]["reason"]
    assert s["param_changes"][0]["name"] == "RR_KP"
    rows = sorted((json.loads(d) for _, d in msgs[c.KEY_FSW_CONTROL]), key=lambda r: r["seq"])
    fresh = [r for r in rows if r["sample_seq"] >= 0]
    k = next(i for i, r in enumerate(fresh) if r["seq"] >= ch["step"])
    before, at = fresh[k - 1], fresh[k]
    recorded = {r["seq"] for r in rows}
    if not set(range(before["seq"], at["seq"] + 1)) <= recorded:
        # In real time the loop's publishers drop rather than block: on a loaded machine a
        # step around the change can be missing from the log, and then its loss is counted.
        assert s["drops"].get("arc-bridge.dropped_seq_gaps", 0) > 0, s["drops"]
        pytest.skip("a step around the change was dropped from the log (counted)")
    assert next(r for r in rows if r["seq"] == ch["step"] - 1)["t_ns"] == ch["t_ns"]
    assert not before["saturated"] and not at["saturated"]
    dt = min(max((at["t_ns"] - before["t_ns"]) * 1e-9, 0.005), 0.02)
    u = [r["p"] + r["i"] + r["d"] for r in (before, at)]
    # bumpless: the command moves only by what the new gains make of the new error ...
    expected = NEW_KP * (at["error_rad_s"] - before["error_rad_s"]) + 0.666 * at["error_rad_s"] * dt
    assert u[1] - u[0] == pytest.approx(expected, abs=1e-9)
    # ... where a plain gain switch would have jumped by the change of Kp times the error
    assert abs((NEW_KP - 1.11) * before["error_rad_s"]) > 1e-3


def test_replay_verifies_a_log_with_an_in_flight_gain_change(session):
    out, _, s = session
    info = arc_sitl("info", str(out / "flight.mcap"))
    assert info.returncode == 0
    assert "RR_KP 1.11 -> 3" in info.stdout
    gaps = json.loads(arc_sitl("info", str(out / "flight.mcap"), "--json").stdout)
    if c.KEY_FSW_CONTROL in gaps["sequence_gaps"]:
        # the real-time loop dropped control records (a loaded machine): re-flying cannot
        # know which sample a lost step took, so it cannot be exact after one
        assert s["drops"].get("arc-bridge.dropped_seq_gaps", 0) > 0, s["drops"]
        pytest.skip("the real-time loop's publishers dropped control records (counted)")
    proc = arc_sitl("replay", str(out / "flight.mcap"), "--verify")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "identical" in proc.stdout


def test_autopilot_version_and_commands_are_answered(session):
    _, seen, _ = session
    # [command, result, to system, to component]: ARM refused as UNSUPPORTED, the request
    # ACCEPTED, both answered to the peer that sent them
    assert sorted(seen["acks"]) == [[400, 3, 255, 190], [512, 0, 255, 190]]
    ((sys_id, comp_id, caps),) = seen["versions"]
    assert (sys_id, comp_id) == (1, 1)
    assert caps & 8192 and caps & 2 and not caps & 32  # MAVLINK2, PARAM_FLOAT; no FTP


def test_sys_status_carries_the_ground_station_links_drop_counts(session):
    out, _, s = session
    # nothing dropped on the ground station's link (Zenoh's real-time drops are another
    # matter, and counted elsewhere)
    assert not [k for k in s["drops"] if "gcs" in k], s["drops"]
    assert all(v == 0 for k, v in s["gcs"].items() if k.startswith("dropped_")), s["gcs"]
    status = [json.loads(d) for _, d in
              read_messages(out / "flight.mcap")["mavlink/bridge/SYS_STATUS"]]
    # a clean link: nothing dropped, nothing lost, whatever the bridge thinned on the way out
    assert status and all(st["errors_comm"] == 0 and st["drop_rate_comm"] == 0
                          for st in status)
    assert s["gcs"]["frames_thinned"] > 0
    assert s["gcs"]["accepted"] >= 6  # heartbeats, parameters and commands


HOSTILE = textwrap.dedent("""
    import json, os, select, socket, struct, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mavlink2
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", int(sys.argv[1])))
    sock.settimeout(0.2)
    print("ready", flush=True)
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    parse = mavlink2.MAVLink(None); parse.robust_parsing = True
    def frame(msg):
        out = msg.pack(mav); mav.seq = (mav.seq + 1) % 256; return out
    bridge, sent, answers, status, over = None, False, [], [], False
    while True:
        if not over and select.select([sys.stdin], [], [], 0)[0]:
            sys.stdin.readline()  # the run has ended: read what is left, then stop
            over = True
            sock.setblocking(False)
        try:
            data, addr = sock.recvfrom(65536)
        except (socket.timeout, BlockingIOError):
            if over:
                break
            continue
        bridge = addr
        for m in parse.parse_buffer(data) or ():
            if m.get_type() == "PARAM_VALUE":
                answers.append([m.param_id, m.param_value])
            if m.get_type() == "SYS_STATUS":
                status.append([m.errors_comm, m.drop_rate_comm])
        if not sent:
            sent = True
            bad_crc = bytearray(frame(mav.param_set_encode(1, 1, b"RR_KP", 9.0, 9)))
            bad_crc[-1] ^= 0x55
            unknown = bytearray(frame(mav.heartbeat_encode(6, 8, 0, 0, 4)))
            unknown[7:10] = b"\\x10\\x27\\x00"  # message id 10000: not in the dialect
            for junk in (b"\\xfd\\x00\\xff garbage \\x00" * 3, bytes(bad_crc), bytes(unknown),
                         frame(mav.set_actuator_control_target_encode(0, 0, 1, 1, [0.2] * 8)),
                         bytes(bad_crc) + frame(mav.param_set_encode(1, 1, b"RR_KI", 0.5, 9))):
                sock.sendto(junk, bridge)
    print(json.dumps({"answers": answers, "status": status}))
""")


def test_hostile_input_from_the_ground_station_is_counted_and_dropped(tmp_path):
    (udp,) = own_ports(1)
    peer = subprocess.Popen([sys.executable, "-c", HOSTILE, str(udp)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert peer.stdout.readline().strip() == "ready"
    run = arc_sitl("run", "--scenario", "ksp", "--mode", "realtime", "--max-time", "3",
                   "--out", str(tmp_path), "--no-plot", "--port", str(own_ports(1)[0]),
                   "--gcs", f"udpout:127.0.0.1:{udp}")
    seen = _told_the_run_is_over(peer)
    assert run.returncode == 0, run.stderr
    seen = json.loads(seen)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["end_reason"] == "max_time"  # the flight went on
    assert seen["answers"] == [["RR_KI", 0.5]]  # the valid frame behind the bad one got through
    assert [(ch["name"], ch["new"]) for ch in s["param_changes"]] == [("RR_KI", 0.5)]
    g = s["gcs"]
    assert g["accepted"] == 1
    assert g["dropped_not_accepted_type"] == 1  # actuator commands: not from a ground station
    assert g["dropped_bad_crc"] == 2 and g["dropped_unknown_msgid"] == 1
    assert g["dropped_garbage_runs"] >= 1 and g["garbage_bytes"] > 0
    assert s["drops"]["arc-bridge.dropped_gcs_bad_crc"] == 2
    # SYS_STATUS says so too: every frame the peer sent was dropped but the last one, and no
    # frame was lost on the way (loopback)
    dropped = g["dropped_garbage_runs"] + 4
    errors = [e for e, _ in seen["status"]]
    assert errors == sorted(errors) and errors[-1] == dropped
    assert seen["status"][-1][1] == round(10_000 * dropped / (dropped + 1))


SIGNED_PEER = textwrap.dedent("""
    import json, os, select, socket, sys, time, hashlib
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mavlink2
    key = bytes.fromhex(open(sys.argv[2]).read().strip())
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", int(sys.argv[1])))
    sock.settimeout(0.2)
    print("ready", flush=True)
    plain = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    signed = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    signed.signing.secret_key = key
    signed.signing.sign_outgoing = True
    signed.signing.link_id = 1
    signed.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    parse = mavlink2.MAVLink(None); parse.robust_parsing = True
    bridge, sent, answers, over = None, False, [], False
    frames = good = 0
    while True:
        if not over and select.select([sys.stdin], [], [], 0)[0]:
            sys.stdin.readline()  # the run has ended: read what is left, then stop
            over = True
            sock.setblocking(False)
        try:
            data, bridge = sock.recvfrom(65536)
        except (socket.timeout, BlockingIOError):
            if over:
                break
            continue
        i = 0
        while i < len(data):  # every frame from the bridge must carry a good signature
            n = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            f = data[i:i + n]
            frames += 1
            good += bool(f[2] & 1) and hashlib.sha256(key + f[:-6]).digest()[:6] == f[-6:]
            i += n
        for m in parse.parse_buffer(data) or ():
            if m.get_type() == "PARAM_VALUE":
                answers.append([m.param_id, m.param_value])
        if not sent:
            sent = True
            for mav, name, value in ((plain, b"RR_KP", 9.0), (signed, b"RR_KI", 0.5)):
                sock.sendto(mav.param_set_encode(1, 1, name, value, 9).pack(mav), bridge)
                mav.seq += 1
    print(json.dumps({"answers": answers, "frames": frames, "good": good}))
""")


def test_with_a_signing_key_unsigned_commands_are_refused_and_signed_ones_applied(tmp_path):
    key = tmp_path / "gcs.key"
    key.write_text(bytes(range(1, 33)).hex() + "\n")
    (udp,) = own_ports(1)
    peer = subprocess.Popen([sys.executable, "-c", SIGNED_PEER, str(udp), str(key)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert peer.stdout.readline().strip() == "ready"
    run = arc_sitl("run", "--scenario", "ksp", "--mode", "realtime", "--max-time", "3",
                   "--out", str(tmp_path / "run"), "--no-plot", "--port", str(own_ports(1)[0]),
                   "--gcs", f"udpout:127.0.0.1:{udp}", "--signing-key", str(key))
    seen = _told_the_run_is_over(peer)
    assert run.returncode == 0, run.stderr
    seen = json.loads(seen)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert seen["answers"] == [["RR_KI", 0.5]]
    assert [(ch["name"], ch["new"]) for ch in s["param_changes"]] == [("RR_KI", 0.5)]
    assert s["gcs"]["dropped_unsigned"] == 1 and s["gcs"]["accepted"] == 1
    assert seen["frames"] > 20 and seen["good"] == seen["frames"]  # the bridge signs, too


@pytest.mark.parametrize("content", [None, ""])
def test_a_configured_key_that_cannot_be_read_is_a_startup_error(tmp_path, content):
    key = tmp_path / "gcs.key"
    if content is not None:
        key.write_text(content)
    run = arc_sitl("run", "--in-process", "--out", str(tmp_path / "run"), "--no-plot",
                   "--signing-key", str(key))
    assert run.returncode == 2
    assert str(key) in run.stderr
    assert not (tmp_path / "run").exists()  # nothing flew
    for cmd in (["bridge.node", "--out", str(tmp_path / "x.mcap"), "--signing-key", str(key)],
                ["flightsw.node", "--serial", "/dev/null", "--signing-key", str(key)]):
        proc = subprocess.run([sys.executable, "-m", *cmd], capture_output=True, text=True,
                              cwd=ROOT, timeout=60)
        assert proc.returncode == 2, proc.stderr
        assert str(key) in proc.stderr
