"""The ``arc-bridge`` process: records every message on ``arc/**`` to one MCAP file, and is
where the stack meets real MAVLink peers.

- Ground station (``--mavlink-out URL``, any pymavlink connection string, e.g.
  ``udpout:127.0.0.1:14550``): the flight software's telemetry goes out at ground-station
  rates (``bridge.gcs``), with the bridge's own HEARTBEAT and SYS_STATUS (component
  ``MAV_COMP_ID_UDP_BRIDGE``) once a second; SYS_STATUS carries the drop counts of every
  MAVLink input (``errors_comm``: frames dropped; ``drop_rate_comm``: dropped or lost, over
  what was sent). What the ground station sends is read
  by a thread, filtered (``bridge.wire.ingress``) and published on ``arc/gcs/mavlink`` for the
  flight software; its answers come back on ``arc/fsw/mavlink``.
- Hardware in the loop (``--hil DEVICE[:BAUD]``), or any flight software over a socket
  (``--hil udpin:HOST:PORT``, ``tcpin:``, ``udpout:``, ``tcp:``): the flight computer on that
  line takes the flight software's place (``bridge.hil``), in real time or in lockstep. Once
  the line is open the bridge says so on stderr, ``HIL line open on URL``, with the port it
  listens on (a free one for port 0).
- Live view (``--foxglove PORT``): the flight served over the Foxglove WebSocket protocol as it
  is recorded (``bridge.live``), on 127.0.0.1 unless ``--foxglove-host`` says otherwise; the
  bridge says where on stderr, ``Foxglove live on ws://HOST:PORT`` (a free port for 0).

It stops when every node of ``--expect`` has sent its report (or has gone away), or on
SIGINT/SIGTERM, and always finishes the MCAP file so it stays readable.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import threading
import time
from collections import deque

from bridge.gcs import Decimator, PeerLink
from bridge.hil import HilLink
from bridge.live import DEFAULT_HOST, LIVE_TEXT, LiveError, LiveServer
from bridge.recorder import (
    MAVLINK_ENCODING,
    Recorder,
    RecordError,
    mavlink_json,
    mavlink_schema,
)
from bridge.wire import contract as c
from bridge.wire.hil_protocol import (
    BRIDGE_COMPONENT,
    LINE_OPEN_TEXT,
    HilError,
    line_load,
    parse_link,
)
from bridge.wire.ingress import GCS_COMMANDS, Decoder, Inbound, sys_status_comm
from bridge.wire.mavlink import Encoder, mavlink2
from bridge.wire.pacing import CpuMeter
from bridge.wire.screen import Rejections, whole_frames
from bridge.wire.zenoh_link import LinkError, Node, Signals, add_link_args, pid

REPORT_OF = {c.KEY_PLANT_REPORT: c.NODE_PLANT, c.KEY_FSW_REPORT: c.NODE_FSW}
WAKE_KEY = "arc/bridge/wake"
# written to the log by the bridge itself, never published: the same key from Zenoh is foreign
OWN_KEYS = frozenset({c.KEY_BRIDGE_REPORT, c.KEY_BRIDGE_MAVLINK, c.KEY_HIL_MAVLINK,
                      c.KEY_LINK_EVENT, WAKE_KEY})
SEQ_CHECKED = (c.KEY_TRUTH, c.KEY_FSW_CONTROL, c.KEY_FSW_MAVLINK)  # and the flight's samples
STATUS_PERIOD_NS = 1_000_000_000  # the bridge's HEARTBEAT and SYS_STATUS
RAW_MAVLINK = frozenset({c.KEY_FSW_MAVLINK, c.KEY_GCS_MAVLINK})  # the raw keys published
HIL_WATCH_S = 0.1  # HIL: how often the heartbeats are looked at while no sample comes
IDLE_DECODE = 256  # payloads decoded at a time, while no message waits: about 3 ms
DECODE_BATCH = 4096  # payloads kept at most: decoded then, idle or not (about 50 ms)
DECODED_PREFIX = {c.KEY_FSW_MAVLINK: c.MAVLINK_DECODED_PREFIX,
                  c.KEY_GCS_MAVLINK: f"{c.MAVLINK_DECODED_PREFIX}/gcs",
                  c.KEY_BRIDGE_MAVLINK: f"{c.MAVLINK_DECODED_PREFIX}/bridge",
                  c.KEY_HIL_MAVLINK: f"{c.MAVLINK_DECODED_PREFIX}/hil"}


class Bridge:
    def __init__(self, node: Node, recorder: Recorder, expect: list[str],
                 mavlink_out: str | None, flush_every_s: float = 0.25,
                 hil: str | None = None, scenario=None, hil_heartbeat_timeout_s: float = 3.0,
                 signing_key: bytes | None = None, live: LiveServer | None = None):
        self.node, self.rec = node, recorder
        self.live = live
        self.live_time = live.time if live is not None else None
        self.sample_key = c.topics(scenario).sample_key if scenario is not None else None
        self.seq_checked = set(SEQ_CHECKED) | {self.sample_key}
        self.flush_every_ns = int(flush_every_s * 1e9)
        self.next_flush_ns = self.flush_every_ns
        self.waiting = set(expect)
        self.inbox = node.inbox(c.KEY_ALL, capacity=1 << 16)
        self.decoder = Decoder()
        self.last_seq: dict[str, int] = {}
        self.last_t_ns = 0
        # raw frames by topic, decoded for viewers while nothing else waits
        self.frames: deque[tuple[str, int, bytes]] = deque()
        self.backlog_max = 0  # most messages read back to back before the inbox ran empty
        self.decoders = {c.KEY_FSW_MAVLINK: self.decoder}  # by topic, across batches
        self.counters = {"messages": 0, "forwarded_payloads": 0, "dropped_seq_gaps": 0,
                         "dropped_bad_frames": 0, "dropped_bad_messages": 0}
        self.rejected = Rejections()  # by key; each also in dropped_bad_messages
        self.lost: list[str] = []  # the nodes that went away without their report
        self.stats: dict[str, float] = {}
        self.cpu: CpuMeter | None = None  # from the start of run()
        self.stop_reason: str | None = None
        self.own = Encoder(component_id=BRIDGE_COMPONENT)  # the bridge's frames to the GCS
        self.next_status_ns = 0
        self.event_seq = itertools.count()
        self.gcs_seq = itertools.count()
        self.fsw_seq = itertools.count()  # HIL: the flight computer's frames, republished
        self._fsw_lock = threading.Lock()
        self.forward: PeerLink | None = None
        self.decimator = Decimator(signing_key=signing_key)
        self.hil: HilLink | None = None
        self.sc = scenario
        self._watch_stop = threading.Event()
        if hil:
            spec = parse_link(hil)
            self.pub_fsw = node.publisher(c.KEY_FSW_MAVLINK)
            sc = scenario
            self.hil = HilLink(hil, sc, hil_heartbeat_timeout_s, self._publish_fsw,
                               signing_key)
            if not spec.is_socket:
                down, up = line_load(sc.timing.imu_rate_hz, sc.timing.control_rate_hz,
                                     spec.baud, self.hil.sample_bytes, self.hil.command_bytes)
                if max(down, up) > 0.8:
                    print(f"arc-bridge: warning: at {spec.baud} baud the flight's traffic "
                          f"fills {100 * down:.0f} % of the line down and {100 * up:.0f} % "
                          f"up: expect latency and losses", file=sys.stderr)
            print(f"arc-bridge: {LINE_OPEN_TEXT} {self.hil.line.url}", file=sys.stderr,
                  flush=True)
            # in lockstep nothing comes while the plant waits for an answer: the heartbeat
            # watch must run all the same
            threading.Thread(target=self._watch_ticker, daemon=True, name="hil-watch").start()
        if mavlink_out:
            udp = mavlink_out.startswith(("udp", "udpin", "udpout", "udpbcast"))
            self.pub_gcs = node.publisher(c.KEY_GCS_MAVLINK)
            self.forward = PeerLink(mavlink_out, Inbound(GCS_COMMANDS, signing_key=signing_key,
                                                         datagrams=udp), self._from_gcs)
        node.on_peer_lost(self._peer_lost)

    # --- called from the link threads ---------------------------------------------------------

    def _from_gcs(self, accepted: list[tuple[object, bytes]]) -> None:
        payload = b"".join(frame for _, frame in accepted)
        self.pub_gcs.put(payload, attachment=c.stamp(self.last_t_ns, next(self.gcs_seq)))

    def _watch_ticker(self) -> None:
        while not self._watch_stop.wait(HIL_WATCH_S):
            self.node.wake(WAKE_KEY)

    def _publish_fsw(self, payload: bytes, t_ns: int) -> None:
        # from the HIL reader thread and the main loop: one at a time, so the sequence
        # numbers go out in order
        with self._fsw_lock:
            self.pub_fsw.put(payload, attachment=c.stamp(t_ns, next(self.fsw_seq)))

    # --- main loop ------------------------------------------------------------------------------

    def _send_gcs(self, payload: bytes, t_ns: int) -> None:
        if self.forward is not None:
            out = self.decimator.select(payload, t_ns)
            if out:
                self.forward.write(out)
                self.counters["forwarded_payloads"] += 1

    def _own_frames(self, frames: bytes, t_ns: int) -> None:
        """Frames the bridge itself sends the ground station: logged, then sent."""
        self.rec.write(c.KEY_BRIDGE_MAVLINK, t_ns, frames, MAVLINK_ENCODING)
        self.frames.append((c.KEY_BRIDGE_MAVLINK, t_ns, frames))
        self._send_gcs(frames, t_ns)

    def input_drops(self) -> tuple[int, int]:
        """SYS_STATUS's (errors_comm, drop_rate_comm) over every MAVLink input of the bridge
        (``ingress.sys_status_comm``): what was dropped or lost on the links, never what the
        bridge itself thins on the way out."""
        return sys_status_comm(link.drop_counts() for link in (self.forward, self.hil)
                               if link is not None)

    def _status(self, t_ns: int) -> None:
        """Once a second of simulated time: the bridge's HEARTBEAT and SYS_STATUS."""
        if self.forward is None or t_ns < self.next_status_ns:
            return
        self.next_status_ns = (t_ns // STATUS_PERIOD_NS + 1) * STATUS_PERIOD_NS
        errors, rate = self.input_drops()
        frames = self.own.heartbeat_as(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER)
        frames += self.own.sys_status(errors, rate)
        self._own_frames(frames, t_ns)

    def _hil_sample(self, t_ns: int, payload: bytes) -> None:
        try:
            sample = self.hil.sample_type.decode(payload)
        except c.ContractError:
            self.counters["dropped_bad_messages"] += 1
            return
        frame = self.hil.send_sample(sample)
        self.rec.write(c.KEY_HIL_MAVLINK, t_ns, frame, MAVLINK_ENCODING)
        self.frames.append((c.KEY_HIL_MAVLINK, t_ns, frame))
        self._hil_watch(t_ns)

    def _hil_watch(self, t_ns: int) -> None:
        """The bridge's heartbeat down the line, and the flight computer's watched."""
        self.hil.beat()
        change = self.hil.check()
        if change is not None:
            kind, text = change
            ev = c.LinkEvent(seq=next(self.event_seq), t_ns=t_ns, link="hil", kind=kind,
                             detail=f"heartbeat timeout {self.hil.heartbeat_timeout_s:g} s")
            self.rec.write_contract(c.KEY_LINK_EVENT, t_ns, ev.encode())
            self._own_frames(text, t_ns)
            print(f"arc-bridge: HIL {kind.replace('_', ' ')} at {t_ns * 1e-9:.2f} s",
                  file=sys.stderr)

    def interrupt(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
        self.node.wake(WAKE_KEY)

    def _peer_lost(self, peer: str) -> None:
        if peer in self.waiting:  # gone without its report
            self.waiting.discard(peer)
            self.counters[f"lost_{peer}"] = 1
            self.lost.append(peer)
            if not self.waiting:
                self.interrupt(f"error: {' and '.join(self.lost)} went away without its "
                               "report")

    def _reject(self, topic: str) -> None:
        self.rejected(topic)
        self.counters["dropped_bad_messages"] += 1

    def _valid(self, topic: str, payload: bytes, t_ns: int, seq: int) -> bool:
        """Whether a message has the contract's form for its key (``bridge.wire.screen``):
        whole MAVLink frames, or a JSON message of the key's type that agrees with its stamp;
        a report must be its node's. Without a scenario, keys of no known type pass as
        they are."""
        if topic in RAW_MAVLINK:
            return whole_frames(payload)
        if topic in OWN_KEYS:
            return False
        cls = self.rec.topics.get(topic)
        if cls is None:
            return self.sample_key is None
        try:
            msg = cls.decode(payload)
        except c.ContractError:
            return False
        if getattr(msg, "t_ns", t_ns) != t_ns or getattr(msg, "seq", seq) != seq:
            return False
        node = REPORT_OF.get(topic)
        return node is None or msg.node == node

    def handle(self, topic: str, payload: bytes, attachment) -> None:
        """Record one message. Hot path: the payload is validated (``_valid``), not used;
        the attachment says time and seq."""
        self.counters["messages"] += 1
        st = c.unstamp(attachment.to_bytes() if attachment is not None else None)
        if st is None or not self._valid(topic, payload, *st):
            self._reject(topic)  # not from a node of ours
            return
        t_ns, seq = st
        if t_ns > self.last_t_ns:
            self.last_t_ns = t_ns
            if self.live_time is not None:
                self.live_time(t_ns)
            if self.flush_every_ns and t_ns >= self.next_flush_ns:
                # bound what a crash of this process can lose: the open chunk goes to disk
                self.rec.flush()
                self.next_flush_ns = t_ns + self.flush_every_ns
        if topic in self.seq_checked:
            last = self.last_seq.get(topic)
            if last is not None and seq != last + 1:
                self.counters["dropped_seq_gaps"] += max(seq - last - 1, 1)
            self.last_seq[topic] = seq
        if topic == c.KEY_FSW_MAVLINK:
            self.rec.write(topic, t_ns, payload, MAVLINK_ENCODING)
            self.frames.append((topic, t_ns, payload))
            if len(self.frames) >= DECODE_BATCH:
                self._decode_frames()
            self._send_gcs(payload, t_ns)
            self._status(t_ns)
            return
        if topic == c.KEY_GCS_MAVLINK:
            self.rec.write(topic, t_ns, payload, MAVLINK_ENCODING)
            self.frames.append((topic, t_ns, payload))
            if self.hil is not None:  # the flight computer answers them over its line
                self.hil.write(payload)
            return
        self.rec.write_contract(topic, t_ns, payload)
        if topic == self.sample_key and self.hil is not None:
            self._hil_sample(t_ns, payload)
        elif topic == c.KEY_TICK and self.hil is not None:  # lockstep: a sample lost
            self.hil.expect(t_ns)
        node = REPORT_OF.get(topic)
        if node is not None:
            self.waiting.discard(node)

    def run(self) -> str:
        self.cpu = CpuMeter()  # to the end of finish(): the decoded copies are the recorder's
        try:
            self._record()
        except RecordError as exc:  # the disk is full: the flight cannot be recorded on
            self.interrupt(f"error: {exc}")
            self._watch_stop.set()
            return self.stop_reason
        if self.stop_reason:
            return self.stop_reason
        if self.lost:  # the log has the others' reports, not this one's: the flight was cut
            return f"error: {' and '.join(self.lost)} went away without its report"
        return "reports_complete"

    def _record(self) -> None:
        recv, try_recv = self.inbox.recv, self.inbox.try_recv
        run = 0
        while self.waiting:
            msg = try_recv()
            if msg is None:  # caught up
                self.backlog_max = max(self.backlog_max, run)
                run = 0
                if len(self.frames) >= IDLE_DECODE:
                    self._decode_frames(IDLE_DECODE)
                    continue
                msg = recv()
            run += 1
            payload = msg.payload.to_bytes()
            if payload == b"":
                if self.stop_reason:
                    break
                if self.hil is not None:
                    self._hil_watch(self.last_t_ns)
                continue
            self.handle(str(msg.key_expr), payload, msg.attachment)
        self._watch_stop.set()
        if self.hil is not None:  # the flight computer's last answers and its counters
            frame = self.hil.end()
            self.rec.write(c.KEY_HIL_MAVLINK, self.last_t_ns, frame, MAVLINK_ENCODING)
            self.frames.append((c.KEY_HIL_MAVLINK, self.last_t_ns, frame))
            time.sleep(0.05)
        # Whatever is already queued belongs in the log too.
        while (msg := self.inbox.try_recv()) is not None:
            payload = msg.payload.to_bytes()
            if payload:
                self.handle(str(msg.key_expr), payload, msg.attachment)

    def _decode_frames(self, n: int | None = None) -> None:
        """The decoded copies, for viewers, of the first ``n`` frames kept (all: None). The
        raw frames go to the log as they come; their decoded copies, the costlier part, while
        the inbox is empty (``IDLE_DECODE`` at a time), at ``DECODE_BATCH`` if it never is,
        and when the log closes: the recorder's reading never waits for more than a few
        milliseconds of decoding, and what it keeps is bounded."""
        decoders, frames = self.decoders, self.frames
        for _ in range(len(frames) if n is None else min(n, len(frames))):
            topic, t_ns, payload = frames.popleft()  # link threads append meanwhile
            dec = decoders.get(topic)
            if dec is None:
                dec = decoders[topic] = Decoder()
            if topic == c.KEY_FSW_MAVLINK:  # whole frames (screened), mostly the commands
                self.rec.write_frames_decoded(t_ns, payload, dec)
                continue
            for m in dec.feed(payload):
                name = f"{DECODED_PREFIX[topic]}/{m.get_type()}"
                schema = mavlink_schema(m) if name not in self.rec.counts else None
                self.rec.write(name, t_ns, mavlink_json(m), "json", schema)

    def finish(self, reason: str, wall_s: float) -> None:
        self._watch_stop.set()
        if self.rec.error is not None:  # nothing more can be written: let go of the file
            self.rec.close()
            if self.forward is not None:
                self.forward.close()
            if self.hil is not None:
                self.hil.close()
            return
        self._decode_frames()
        if self.cpu is not None:
            self.stats.update(self.cpu.summary("loop"))
        self.stats["inbox_backlog_max"] = float(self.backlog_max)
        st = self.decoder.stats
        self.counters["dropped_bad_frames"] = st.bad_frames
        # In HIL the flight computer's losses on the line are counted by the link itself
        # (dropped_hil_seq_gaps); the log's copy has the same holes, and those its failsafe cut.
        self.counters["dropped_mavlink_seq_gaps" if self.hil is None
                      else "mavlink_seq_gaps_in_log"] = st.seq_gaps
        if self.forward is not None:
            for k, v in self.forward.counters().items():
                self.counters[f"dropped_gcs_{k[8:]}" if k.startswith("dropped_")
                              else f"gcs_{k}"] = v
            self.counters.update(gcs_frames_sent=self.decimator.kept,
                                 gcs_frames_thinned=self.decimator.thinned,
                                 gcs_bytes_in=self.forward.bytes_in,
                                 gcs_bytes_out=self.forward.bytes_out)
            self.forward.close()
        if self.hil is not None:
            counters, stats = self.hil.report()
            self.counters.update(counters)
            self.stats.update(stats)
            self.hil.close()
        self.counters.update(self.rejected.counters())
        report = c.NodeReport(node=c.NODE_BRIDGE, pid=pid(), reason=reason,
                              sim_time_s=self.last_t_ns * 1e-9, wall_time_s=wall_s,
                              steps=self.counters["messages"], counters=self.counters,
                              stats=self.stats)
        self.rec.write_contract(c.KEY_BRIDGE_REPORT, self.last_t_ns, report.encode())
        if self.live is not None and not self.live.stop():  # the report was the last served
            print(f"arc-bridge: a Foxglove client was not reading; its connection to "
                  f"{self.live.url} is dropped", file=sys.stderr)
        self.rec.close()


def _key_value(text: str) -> str:
    if "=" not in text or text.startswith("="):
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return text


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="arc-bridge", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="MCAP file to write")
    p.add_argument("--mavlink-out", default=None, metavar="URL",
                   help="pymavlink connection string to forward MAVLink to, "
                        "e.g. udpout:127.0.0.1:14550")
    p.add_argument("--expect", action="append", default=None, metavar="NODE",
                   help=f"node whose report ends the recording (repeatable; default: "
                        f"{c.NODE_PLANT} and {c.NODE_FSW})")
    p.add_argument("--scenario", default=None, metavar="NAME|FILE",
                   help="scenario of the flight, stored in the log so it can be replayed")
    p.add_argument("--flush-every", type=float, default=0.25, metavar="S",
                   help="write the log out every S seconds of simulated time, so a crash "
                        "loses at most that much (default 0.25; 0: only when chunks fill)")
    p.add_argument("--nice", type=int, default=10,
                   help="lower this process's CPU priority by this much (default 10): the "
                        "recorder must keep up, not compete with the control loop")
    p.add_argument("--hil", default=None, metavar="LINE",
                   help="hardware in the loop: IMU samples out as HIL_SENSOR on this line, the "
                        "flight computer's fin commands back from it: a serial DEVICE[:BAUD] "
                        "(default baud 230400) or a socket, udpin:HOST:PORT, tcpin:HOST:PORT "
                        "(port 0: a free one), udpout:HOST:PORT, tcp:HOST:PORT (needs "
                        "--scenario)")
    p.add_argument("--hil-heartbeat-timeout", type=float, default=3.0, metavar="S",
                   help="with --hil: no HEARTBEAT from the flight computer for this long puts "
                        "the fins to neutral until it is back (default 3)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing on the ground-station and HIL links with the key "
                        "in FILE (64 hex characters): unsigned, wrongly signed and replayed "
                        "frames are dropped and counted, what the bridge sends is signed")
    p.add_argument("--foxglove", type=int, default=None, metavar="PORT",
                   help="serve the flight live over the Foxglove WebSocket protocol on PORT "
                        "(0: a free one), the channels and schemas of the log")
    p.add_argument("--foxglove-host", default=DEFAULT_HOST, metavar="HOST",
                   help=f"with --foxglove: the address to listen on (default {DEFAULT_HOST}, "
                        "this machine only; 0.0.0.0: every interface)")
    p.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE", type=_key_value,
                   help="run metadata to store in the MCAP file (repeatable)")
    add_link_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    Signals.block()
    args = build_parser().parse_args(argv)
    meta = dict(kv.split("=", 1) for kv in args.meta)
    expect = args.expect or [c.NODE_PLANT, c.NODE_FSW]
    if args.nice:
        os.nice(args.nice)
    key = None
    if args.signing_key:
        from bridge.wire.signing import SigningKeyError, load_signing_key

        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyError as exc:
            print(f"arc-bridge: {exc}", file=sys.stderr)
            return 2
    sc = None
    if args.hil and not args.scenario:
        print("arc-bridge: --hil needs --scenario (the sensors' units and axes)",
              file=sys.stderr)
        return 2
    if args.hil and args.hil_heartbeat_timeout <= 0:
        print("arc-bridge: --hil-heartbeat-timeout must be positive", file=sys.stderr)
        return 2
    if args.scenario:
        from bridge.wire import scenario as scn

        try:
            sc = scn.load(args.scenario)
            if args.hil:
                parse_link(args.hil)
        except (scn.ScenarioError, HilError) as exc:
            print(f"arc-bridge: {exc}", file=sys.stderr)
            return 2
    try:
        node = Node(c.NODE_BRIDGE, args.listen, args.connect, args.zenoh_config)
    except LinkError as exc:
        print(f"arc-bridge: {exc}", file=sys.stderr)
        return 3
    with node:
        try:
            recorder = Recorder(args.out, metadata=meta,
                                topics=c.topics(sc, meta.get("controller")).json
                                if sc is not None else None)
        except OSError as exc:
            print(f"arc-bridge: cannot record to {args.out}: {exc}", file=sys.stderr)
            return 2
        try:
            if sc is not None:
                recorder.attach_scenario(sc)
        except (OSError, ValueError) as exc:
            recorder.close()
            print(f"arc-bridge: cannot store the scenario {args.scenario}: {exc}",
                  file=sys.stderr)
            return 2
        live = None
        if args.foxglove is not None:
            try:
                live = LiveServer(recorder, args.foxglove_host, args.foxglove)
            except LiveError as exc:
                recorder.close()
                print(f"arc-bridge: {exc}", file=sys.stderr)
                return 2
            print(f"arc-bridge: {LIVE_TEXT} {live.url}", file=sys.stderr, flush=True)
        try:
            bridge = Bridge(node, recorder, expect, args.mavlink_out, args.flush_every,
                            args.hil, sc, args.hil_heartbeat_timeout, key, live)
        except Exception as exc:  # a bad connection string or serial device, mostly
            if live is not None:
                live.stop()
            recorder.close()
            print(f"arc-bridge: {exc}", file=sys.stderr)
            return 2
        Signals(lambda sig: (bridge.interrupt(f"error: stopped by signal {sig}"),
                             node.interrupt(f"stopped by signal {sig}")))
        try:
            node.wait_for(args.wait_for, args.startup_timeout)
            # The flight starts when the bridge announces itself: in HIL, not before the flight
            # computer is there.
            if bridge.hil is not None and not bridge.hil.wait_for_heartbeat(
                    args.startup_timeout, lambda: bridge.stop_reason is not None):
                raise LinkError((bridge.stop_reason or "").removeprefix("error: ") or
                                f"no HEARTBEAT from the flight computer on "
                                f"{bridge.hil.line.url} within {args.startup_timeout:g} s")
        except LinkError as exc:
            bridge.finish(f"error: {exc}", 0.0)
            print(f"arc-bridge: {exc}", file=sys.stderr)
            return 3
        node.announce()
        t0 = time.perf_counter()
        reason = "error"
        try:
            reason = bridge.run()
        finally:
            bridge.finish(reason, time.perf_counter() - t0)
        if recorder.error is not None:
            print(f"arc-bridge: {recorder.error}", file=sys.stderr)
    return 1 if reason.startswith("error") else 0


if __name__ == "__main__":
    sys.exit(main())
