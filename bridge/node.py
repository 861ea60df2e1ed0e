"""The ``arc-bridge`` process: records every message on ``arc/**`` to one MCAP file and
forwards the flight software's MAVLink frames, byte for byte, to a pymavlink connection string
(``udpout:127.0.0.1:14550`` for a ground station).

It stops when every node of ``--expect`` has sent its report (or has gone away), or on
SIGINT/SIGTERM, and always finishes the MCAP file so it stays readable.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from bridge import contract as c
from bridge.mavlink_codec import Decoder
from bridge.recorder import MAVLINK_ENCODING, Recorder
from bridge.scenario import ScenarioError
from bridge.scenario import resolve as resolve_scenario
from bridge.zenoh_link import LinkError, Node, Signals, add_link_args, pid

REPORT_OF = {c.KEY_PLANT_REPORT: c.NODE_PLANT, c.KEY_FSW_REPORT: c.NODE_FSW}
WAKE_KEY = "arc/bridge/wake"
SEQ_CHECKED = (c.KEY_IMU, c.KEY_TRUTH, c.KEY_FSW_CONTROL, c.KEY_FSW_MAVLINK)


class Bridge:
    def __init__(self, node: Node, recorder: Recorder, expect: list[str],
                 mavlink_out: str | None, flush_every_s: float = 0.25):
        self.node, self.rec = node, recorder
        self.flush_every_ns = int(flush_every_s * 1e9)
        self.next_flush_ns = self.flush_every_ns
        self.waiting = set(expect)
        self.inbox = node.inbox(c.KEY_ALL, capacity=1 << 16)
        self.decoder = Decoder()
        self.forward = None
        if mavlink_out:
            from pymavlink import mavutil

            self.forward = mavutil.mavlink_connection(mavlink_out, source_system=255)
        self.last_seq: dict[str, int] = {}
        self.last_t_ns = 0
        self.frames: list[tuple[int, bytes]] = []  # decoded for viewers when the log closes
        self.counters = {"messages": 0, "forwarded_payloads": 0, "dropped_seq_gaps": 0,
                         "dropped_bad_frames": 0, "dropped_bad_messages": 0}
        self.stop_reason: str | None = None
        node.on_peer_lost(self._peer_lost)

    def interrupt(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
        self.node.wake(WAKE_KEY)

    def _peer_lost(self, peer: str) -> None:
        if peer in self.waiting:  # gone without its report
            self.waiting.discard(peer)
            self.counters[f"lost_{peer}"] = 1
            if not self.waiting:
                self.interrupt(f"error: {peer} went away")

    def handle(self, topic: str, payload: bytes, attachment) -> None:
        """Record one message. Hot path: no decoding, the attachment says time and seq."""
        self.counters["messages"] += 1
        st = c.unstamp(attachment.to_bytes() if attachment is not None else None)
        if st is None:
            self.counters["dropped_bad_messages"] += 1  # not from a node of ours
            return
        t_ns, seq = st
        if t_ns > self.last_t_ns:
            self.last_t_ns = t_ns
            if self.flush_every_ns and t_ns >= self.next_flush_ns:
                # bound what a crash of this process can lose: the open chunk goes to disk
                self.rec.flush()
                self.next_flush_ns = t_ns + self.flush_every_ns
        if topic in SEQ_CHECKED:
            last = self.last_seq.get(topic)
            if last is not None and seq != last + 1:
                self.counters["dropped_seq_gaps"] += max(seq - last - 1, 1)
            self.last_seq[topic] = seq
        if topic == c.KEY_FSW_MAVLINK:
            self.rec.write(topic, t_ns, payload, MAVLINK_ENCODING)
            self.frames.append((t_ns, payload))
            if self.forward is not None:
                self.forward.write(payload)
                self.counters["forwarded_payloads"] += 1
            return
        if topic not in c.JSON_TOPICS:
            return
        self.rec.write_contract(topic, t_ns, payload)
        node = REPORT_OF.get(topic)
        if node is not None:
            self.waiting.discard(node)

    def run(self) -> str:
        recv = self.inbox.recv
        while self.waiting:
            msg = recv()
            payload = msg.payload.to_bytes()
            if payload == b"":
                if self.stop_reason:
                    break
                continue
            self.handle(str(msg.key_expr), payload, msg.attachment)
        # Whatever is already queued belongs in the log too.
        while (msg := self.inbox.try_recv()) is not None:
            payload = msg.payload.to_bytes()
            if payload:
                self.handle(str(msg.key_expr), payload, msg.attachment)
        return self.stop_reason or "reports_complete"

    def finish(self, reason: str, wall_s: float) -> None:
        # Decoding every frame live would cost the recorder more than the rest of its work
        # together and slow a lockstep flight down; the raw frames went to the log as they
        # came, the decoded copies for viewers are added here.
        for t_ns, payload in self.frames:
            self.rec.write_mavlink_decoded(t_ns, self.decoder.feed(payload))
        st = self.decoder.stats
        self.counters["dropped_bad_frames"] = st.bad_frames
        self.counters["dropped_mavlink_seq_gaps"] = st.seq_gaps
        report = c.NodeReport(node=c.NODE_BRIDGE, pid=pid(), reason=reason,
                              sim_time_s=self.last_t_ns * 1e-9, wall_time_s=wall_s,
                              steps=self.counters["messages"], counters=self.counters)
        self.rec.write_contract(c.KEY_BRIDGE_REPORT, self.last_t_ns, report.encode())
        self.rec.close()
        if self.forward is not None:
            self.forward.close()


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
    try:
        node = Node(c.NODE_BRIDGE, args.listen, args.connect)
    except LinkError as exc:
        print(f"arc-bridge: {exc}", file=sys.stderr)
        return 3
    with node:
        try:
            recorder = Recorder(args.out, metadata=meta)
        except OSError as exc:
            print(f"arc-bridge: cannot record to {args.out}: {exc}", file=sys.stderr)
            return 2
        try:
            if args.scenario:
                recorder.attach_scenario(resolve_scenario(args.scenario))
        except (OSError, ScenarioError, ValueError) as exc:  # TOMLDecodeError is a ValueError
            recorder.close()
            print(f"arc-bridge: cannot store the scenario {args.scenario}: {exc}",
                  file=sys.stderr)
            return 2
        try:
            bridge = Bridge(node, recorder, expect, args.mavlink_out, args.flush_every)
        except Exception as exc:  # a bad connection string, mostly
            recorder.close()
            print(f"arc-bridge: {exc}", file=sys.stderr)
            return 2
        Signals(lambda sig: bridge.interrupt(f"error: stopped by signal {sig}"))
        try:
            node.wait_for(args.wait_for, args.startup_timeout)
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
    return 1 if reason.startswith("error") else 0


if __name__ == "__main__":
    sys.exit(main())
