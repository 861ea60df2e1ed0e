"""Watching a flight live: ``arc-sitl run --foxglove PORT`` serves it over the Foxglove
WebSocket protocol (foxglove-sdk's server in arc-bridge), and the shipped layout plots fields
that exist.

The client is this file's own, on the ``websockets`` package, speaking the protocol as a viewer
does: the subprotocol ``foxglove.sdk.v1``, the server's ``serverInfo`` and ``advertise`` JSON,
a ``subscribe`` for one channel, and binary message-data frames (opcode 1, subscription id
u32, log time u64, payload, little-endian). What it receives is checked against the MCAP file
the same run wrote (docs/running.md, "Watching a flight live").
"""

from __future__ import annotations

import itertools
import json
import re
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from bridge.wire import contract as c
from bridge.wire import scenario as scn

from sitl_helpers import ROOT, arc_sitl, free_port_pair, read_messages

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 1  # the server's binary opcodes
TIME = 2
SUB_ID = 42
LAYOUT = ROOT / "docs" / "foxglove" / "arc-sitl-layout.json"
PEER = f"{sys.executable} {ROOT / 'tests' / 'hil_peer.py'} {{url}}"


def _start(tmp_path: Path, port: int, *flags: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "bridge.tools.cli", "run", "--no-plot", "--out", str(tmp_path),
         "--port", str(free_port_pair()), "--foxglove", str(port), *flags],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        stdin=subprocess.DEVNULL)


def _connect(port: int, run: subprocess.Popen):
    """The run says where it serves before the bridge listens: try until it does, for as long
    as the run is going."""
    said = f"served live on ws://127.0.0.1:{port} "
    lines = []
    while not (lines and said in lines[-1]):
        lines.append(run.stderr.readline())
        assert lines[-1], f"the run never said where it serves: {lines}"
    while True:
        try:
            # no keepalive pings: a client that stops reading would time itself out
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None,
                           ping_interval=None)
        except OSError:
            assert run.poll() is None, f"the run ended before it served: {run.stderr.read()}"
            time.sleep(0.02)


def _next_text(ws) -> dict:
    """The server's next JSON message. The flight's clock goes to every client as it runs, so
    a time message can come between any two of a new client's (the SDK orders them per
    client, not against its broadcasts): those are passed over."""
    while isinstance(frame := ws.recv(), bytes):
        assert frame[0] == TIME, frame[:1]
    return json.loads(frame)


def _watch(ws, run: subprocess.Popen, topic: str) -> tuple[dict, dict, list]:
    """serverInfo, the advertised channel of ``topic``, and (log time, payload, the run still
    going) of every message of it until the server closes the connection."""
    assert ws.subprotocol == SUBPROTOCOL
    info = _next_text(ws)
    assert info["op"] == "serverInfo", info
    first = _next_text(ws)
    # every channel of the flight at once, as the client connects (they are declared first)
    assert first["op"] == "advertise", first
    info["first_advertised"] = {ch["topic"] for ch in first["channels"]}
    channel = None
    received = []
    try:
        for frame in itertools.chain([json.dumps(first)], ws):
            if isinstance(frame, str):
                msg = json.loads(frame)
                assert msg["op"] != "status", msg  # what the server says of a bad request
                if msg["op"] == "advertise" and channel is None:
                    channel = next((ch for ch in msg["channels"] if ch["topic"] == topic), None)
                    if channel is not None:
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": SUB_ID, "channelId": channel["id"]}]}))
                continue
            if frame[0] == MESSAGE_DATA:
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                assert sub == SUB_ID
                received.append((log_time, bytes(frame[13:]), run.poll() is None))
            else:
                assert frame[0] == TIME, frame[:1]
    except ConnectionClosed:  # the bridge stops its server when the flight is over
        pass
    return info, channel, received


def _mcap_channel(path: Path, topic: str) -> tuple[object, object, list]:
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        channel = next(ch for ch in summary.channels.values() if ch.topic == topic)
        schema = summary.schemas[channel.schema_id]
        rows = [(m.log_time, m.data) for _, ch, m in reader.iter_messages(topics=[topic])]
    return channel, schema, rows


def _check_served(tmp_path: Path, run: subprocess.Popen, info: dict, channel: dict,
                  received: list, topic: str, scenario: str) -> None:
    out, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    assert "time" in info["capabilities"]  # the clock is the flight's
    assert channel is not None, f"{topic} was never advertised"
    flight = c.topics(scn.load(scenario)).json
    assert info["first_advertised"] == set(flight) | set(c.RAW_MAVLINK_TOPICS)
    cls = flight[topic]
    mcap_channel, schema, logged = _mcap_channel(tmp_path / "flight.mcap", topic)
    # the same channel and schema as the log
    assert (channel["encoding"], channel["schemaName"], channel["schemaEncoding"]) == (
        mcap_channel.message_encoding, schema.name, schema.encoding) == (
        "json", f"arc.{cls.__name__}", "jsonschema")
    assert json.loads(channel["schema"]) == json.loads(schema.data) == cls.json_schema()
    # received during the flight, in order and in time, each one what the log holds
    assert len(received) >= 50 and received[0][2], received[:1]
    assert set((t, d) for t, d, _ in received) <= set(logged)
    times = [t for t, _, _ in received]
    msgs = [cls.decode(d) for _, d, _ in received]
    seqs = [m.seq for m in msgs]
    assert all(a < b for a, b in zip(seqs, seqs[1:], strict=False))
    # in time: a message's time is never before the one before it, but in real time a control
    # step that held without a sample (``sample_seq`` -1, the time its own clock's) can be
    # followed by the step answering the sample that came late, at that sample's time
    for (a, m), b in zip(zip(times, msgs, strict=True), times[1:], strict=False):
        assert a <= b or getattr(m, "sample_seq", None) == -1, (a, b, m)
    assert times[-1] - times[0] >= 0.5e9
    for t, payload, _ in received:
        assert cls.decode(payload).t_ns == t


@pytest.mark.integration
def test_a_client_of_its_own_watches_the_fsw_control_of_a_real_time_flight(tmp_path):
    port = free_port_pair()
    run = _start(tmp_path, port, "--mode", "realtime", "--max-time", "3")
    try:
        with _connect(port, run) as ws:
            info, channel, received = _watch(ws, run, c.KEY_FSW_CONTROL)
        _check_served(tmp_path, run, info, channel, received, c.KEY_FSW_CONTROL, "vanguard")
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()


@pytest.mark.integration
def test_a_hil_flight_is_served_live_too(tmp_path):
    """No flightsw there: the plant's truth, as the bridge records it, flown in lockstep by a
    flight computer on a socket that answers each sample 5 ms late."""
    port = free_port_pair()
    run = _start(tmp_path, port, "--scenario", "ksp", "--max-time", "1.5", "--hil",
                 "udpin:127.0.0.1:0", "--fsw-exec", f"{PEER} --late 0.005")
    try:
        with _connect(port, run) as ws:
            info, channel, received = _watch(ws, run, c.KEY_TRUTH)
        _check_served(tmp_path, run, info, channel, received, c.KEY_TRUTH, "ksp")
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()


@pytest.mark.integration
def test_a_client_that_stops_reading_never_holds_a_lockstep_flight_up(tmp_path):
    """Subscribed to every channel, then reading nothing more (the client's queue fills and it
    leaves the rest in the socket) while a lockstep flight flies 20 s, thousands of messages
    beyond what the server queues for a client: the flight goes on at full speed and the log
    holds every message."""
    port = free_port_pair()
    run = _start(tmp_path, port, "--max-time", "20")
    try:
        with _connect(port, run) as ws:
            assert _next_text(ws)["op"] == "serverInfo"
            subscribed = set()
            while c.KEY_FSW_CONTROL not in subscribed:
                frame = ws.recv()
                if not isinstance(frame, str):  # the clock, or a message: not read here
                    continue
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": ch["id"], "channelId": ch["id"]} for ch in msg["channels"]]}))
                    subscribed |= {ch["topic"] for ch in msg["channels"]}
            out, err = run.communicate(timeout=240)  # and read no more
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 0, err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["end_reason"] == "max_time" and s["dropped_messages"] == 0  # no sequence gap
    (report,) = [c.NodeReport.decode(d) for _, d in
                 read_messages(tmp_path / "flight.mcap")[c.KEY_FSW_REPORT]]
    assert report.steps == s["control_steps"] == 2000  # every step of the flight is logged


def test_foxglove_is_refused_where_it_cannot_serve(tmp_path):
    r = arc_sitl("run", "--in-process", "--foxglove", "--out", str(tmp_path / "a"))
    assert r.returncode == 1 and "--in-process has none" in r.stderr, r.stderr
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = arc_sitl("run", "--foxglove", str(port), "--out", str(tmp_path / "b"))
    assert r.returncode == 1 and f"port {port}: it is in use" in r.stderr, r.stderr
    assert not (tmp_path / "b" / "flight.mcap").exists()  # nothing was started
    r = arc_sitl("run", "--foxglove", "0", "--out", str(tmp_path / "c"))
    assert r.returncode == 1 and "0 is not a port" in r.stderr, r.stderr


# --- the layout ------------------------------------------------------------------------------


def _panels(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panels(node["first"]) + _panels(node["second"])


def _field_exists(schema: dict, path: str) -> bool:
    """``path`` (``a.b``, ``a[0]``) names a number or boolean of the JSON schema."""
    node = schema
    for name, index in re.findall(r"\.?([A-Za-z_]\w*)((?:\[\d+\])*)", path):
        node = node.get("properties", {}).get(name)
        if node is None:
            return False
        for i in re.findall(r"\[(\d+)\]", index):
            items = node.get("prefixItems") or []
            if int(i) >= len(items):
                return False
            node = items[int(i)]
    kind = node.get("type")
    return bool({"number", "integer", "boolean"} & set(kind if isinstance(kind, list) else [kind]))


def test_the_layout_plots_only_what_the_rocket_flight_publishes():
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    assert sorted(_panels(layout["layout"])) == sorted(panels)
    flight = c.topics(scn.load("vanguard"))
    plotted = set()
    for pid, cfg in panels.items():
        assert pid.startswith("Plot!"), pid
        assert cfg["foxglovePanelTitle"] and cfg["paths"]
        for series in cfg["paths"]:
            m = re.fullmatch(r"([\w/-]+)(\..+)", series["value"])
            assert m, series["value"]
            topic, field = m.groups()
            assert topic in flight.json, f"{pid}: {topic} is not a topic of the flight"
            assert _field_exists(flight.json[topic].json_schema(), field), \
                f"{pid}: {series['value']} is not a field of {flight.json[topic].__name__}"
            assert series["timestampMethod"] == "receiveTime"  # the server's clock, the log's
            plotted.add(series["value"])
    # what the layout is for: roll rate, fin commands, altitude, speed, dynamic pressure
    assert {f"{c.KEY_FSW_CONTROL}.measurement_rad_s", f"{c.KEY_FSW_CONTROL}.output_rad",
            f"{c.KEY_TRUTH}.roll_rate_rad_s", f"{c.KEY_TRUTH}.fin_pos_rad",
            f"{c.KEY_TRUTH}.altitude_m", f"{c.KEY_TRUTH}.speed_m_s",
            f"{c.KEY_TRUTH}.qbar_pa"} <= plotted
