"""The lockstep protocol seen from outside: a test process speaks Zenoh to a real plant-server
or flightsw process and misbehaves on purpose (lost, duplicated, reordered, stale messages),
and a real pymavlink peer listens to what the bridge forwards."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from bridge.wire import contract as c
from bridge.wire.ingress import Decoder
from bridge.wire.mavlink import Encoder, fin_command_of
from bridge.wire.zenoh_link import Node, tcp
from plant_server.vehicles.rocket import ImuSample

from sitl_helpers import ROOT, arc_sitl, fin_commands, recv_within, scenario_copy

pytestmark = pytest.mark.integration


def _start(module: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", module, *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _sample(seq: int) -> ImuSample:
    return ImuSample(seq=seq, t_ns=seq * 10_000_000, gyro=(0.1, 0.0, 0.0),
                       accel=(0.0, 0.0, 0.0), baro_alt_m=0.0)


def test_flight_software_counts_lost_duplicated_and_reordered_samples(port):
    fsw = _start("flightsw.node", "--listen", tcp(port))
    try:
        with Node(c.NODE_PLANT, connect=[tcp(port)]) as node:
            answers = node.inbox(c.KEY_FSW_MAVLINK)
            reports = node.inbox(c.KEY_FSW_REPORT)
            node.wait_for([c.NODE_FSW], timeout_s=30)
            pub = node.publisher(c.KEY_IMU)
            for seq in (0, 1, 1, 3, 2, 4):  # duplicate 1, lose 2, then 2 arrives late
                s = _sample(seq)
                pub.put(s.encode(), attachment=c.stamp(s.t_ns, s.seq))
            pub.put(b"not json", attachment=c.stamp(0, 99))
            answered = []
            decoder = Decoder()
            while len(answered) < 4:
                for m in decoder.feed(recv_within(answers, what="answer").payload.to_bytes()):
                    if cmd := fin_command_of(m):
                        answered.append(cmd[0])
            end = c.NodeReport(node=c.NODE_PLANT, pid=0, reason="max_time", sim_time_s=0.04,
                               wall_time_s=0.0, steps=5)
            node.session.put(c.KEY_PLANT_REPORT, end.encode(), attachment=c.stamp(0, 0))
            report = c.NodeReport.decode(recv_within(reports, what="report").payload.to_bytes())
    finally:
        fsw.wait(timeout=30)
    assert answered == [0, 10_000, 30_000, 40_000]  # time_usec of samples 0, 1, 3, 4
    k = report.counters
    assert k["dropped_duplicate_samples"] == 1
    assert k["dropped_lost_samples"] == 1
    assert k["dropped_out_of_order_samples"] == 1
    assert k["dropped_bad_samples"] == 1
    assert fsw.returncode == 0


def test_plant_drops_stale_answers_and_waits_for_the_right_one(port):
    plant = _start("plant_server.node", "--listen", tcp(port), "--max-time", "0.05",
                   "--wait-for", c.NODE_FSW)
    enc = Encoder()
    try:
        with Node(c.NODE_FSW, connect=[tcp(port)]) as node:
            samples = node.inbox(c.KEY_IMU)
            reports = node.inbox(c.KEY_PLANT_REPORT)
            pub = node.publisher(c.KEY_FSW_MAVLINK)
            node.announce()
            seen = []
            while len(seen) < 5:
                s = ImuSample.decode(recv_within(samples, what="sample").payload.to_bytes())
                seen.append(s.seq)
                t_us = s.t_ns // 1000
                if s.seq >= 1:  # first an answer to the previous sample: must be ignored
                    pub.put(enc.fin_command(t_us - 10_000, [0.1, 0.1], 0.17),
                            attachment=c.stamp(s.t_ns, s.seq))
                pub.put(enc.fin_command(t_us, [0.0, 0.0], 0.17),
                        attachment=c.stamp(s.t_ns, s.seq))
            report = c.NodeReport.decode(recv_within(reports, what="report").payload.to_bytes())
    finally:
        plant.wait(timeout=30)
    assert seen == [0, 1, 2, 3, 4]
    assert report.reason == "max_time"
    assert report.counters["dropped_stale_answers"] == 4
    assert report.counters["answers"] == 5
    assert plant.returncode == 0


def test_plant_gives_up_when_no_answer_comes(port, tmp_path):
    sc = scenario_copy(tmp_path, lambda t: t.replace("answer_timeout_s = 5.0",
                                                     "answer_timeout_s = 0.5"))
    plant = _start("plant_server.node", "--scenario", str(sc), "--listen", tcp(port),
                   "--wait-for", c.NODE_FSW)
    with Node(c.NODE_FSW, connect=[tcp(port)]) as node:
        node.announce()
        out, _ = plant.communicate(timeout=30)  # never answers
    assert plant.returncode == 1
    assert "no fin command within 0.5 s" in out


LISTENER = textwrap.dedent("""
    import json, select, socket, sys
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(sys.argv[1], dialect="common")
    for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
        try:  # room for the whole flight, so a busy machine cannot overflow the socket
            conn.port.setsockopt(socket.SOL_SOCKET, opt, 16 * 1024 * 1024)
            break
        except OSError:
            pass
    print("ready", flush=True)
    # Listen until told the run is over (a line on stdin), then take what is left in the
    # socket: a silence says nothing, the run may not even have started sending.
    counts, over = {}, False
    while True:
        if not over and select.select([sys.stdin], [], [], 0)[0]:
            sys.stdin.readline()
            over = True
        m = conn.recv_match(blocking=not over, timeout=0.2)
        if m is None:
            if over:
                break
            continue
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        if m.get_type() == "HEARTBEAT":
            counts[f"heartbeat_type_{m.get_srcComponent()}"] = m.type
    print(json.dumps(counts))
""")


def test_bridge_forwards_mavlink_to_a_ground_station_peer(tmp_path, port):
    udp = port + 7
    listener = subprocess.Popen([sys.executable, "-c", LISTENER, f"udpin:127.0.0.1:{udp}"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert listener.stdout.readline().strip() == "ready"  # bound: nothing will be missed
        run = arc_sitl("run", "--out", str(tmp_path), "--no-plot", "--port", str(port),
                       "--gcs", f"udpout:127.0.0.1:{udp}")
        out, _ = listener.communicate("over\n", timeout=90)  # the run has ended: it sent all
    finally:
        if listener.poll() is None:
            listener.kill()
    assert run.returncode == 0, run.stderr
    counts = json.loads(out)
    steps = json.loads((tmp_path / "summary.json").read_text())["control_steps"]
    # thinned to 10 Hz of the flight's clock; loopback UDP: nothing lost
    tenths = len({t // 100_000_000 for t, _ in fin_commands(tmp_path / "flight.mcap")})
    assert tenths == pytest.approx(steps / 10, abs=1)
    assert counts["ACTUATOR_OUTPUT_STATUS"] == tenths
    assert counts["SERVO_OUTPUT_RAW"] == tenths
    assert counts["HEARTBEAT"] >= 40  # the flight software's and the bridge's, 1 Hz each
    assert counts["SYS_STATUS"] == pytest.approx(steps / 100, abs=1.5)
    assert counts["heartbeat_type_1"] == 9  # the autopilot: MAV_TYPE_ROCKET
    assert counts["heartbeat_type_240"] == 18  # the bridge: MAV_TYPE_ONBOARD_CONTROLLER
