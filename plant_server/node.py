"""The ``plant-server`` process: steps the scenario's vehicle and talks to the flight software
over Zenoh. The same for every vehicle (``VehicleSpec.plant`` builds the simulation).

Lockstep (default): publish the sensor sample of time t; if it falls on a control period, block
until the flight software's ACTUATOR_OUTPUT_STATUS for exactly that sample arrives
(``time_usec`` == the sample's time); then integrate to the next sample. Answers for older
samples are counted and dropped; a missing answer ends the run after ``answer_timeout_s``.
A sample lost to an ``imu:drop`` fault is not waited for; its sequence number is skipped, so
the flight software sees the gap.

Realtime: the plant integrates one sample period ahead, sleeps until the wall clock reaches it,
publishes, and applies the newest command that has arrived by then.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from bridge.wire import contract as c
from bridge.wire import scenario as scn
from bridge.wire.ingress import Decoder
from bridge.wire.mavlink import fin_command_of, fin_frame_of, frame_size
from bridge.wire.pacing import CpuMeter, Spread
from bridge.wire.screen import Rejections, stamp_of, whole_frames
from bridge.wire.zenoh_link import LinkError, Node, Signals, Watchdog, add_link_args, pid


class Flight:
    """One flight of the plant behind a Zenoh node."""

    def __init__(self, node: Node, sc: scn.Scenario, mode: str, peers: list[str]):
        self.node, self.sc, self.mode = node, sc, mode
        self.peers = set(peers)  # the nodes the flight needs; others may come and go
        self.plant = sc.vehicle_spec.plant(sc)
        self.until = scn.until(sc)
        self.n_actuators = len(sc.vehicle_spec.actuators(sc))
        self.answers = node.inbox(c.KEY_FSW_MAVLINK)
        self.pub_sample = node.publisher(c.topics(sc).sample_key)
        self.pub_event = node.publisher(c.KEY_PLANT_EVENT)
        self.pub_truth = node.publisher(c.KEY_TRUTH)
        self.pub_report = node.publisher(c.KEY_PLANT_REPORT)
        self.pub_fault = node.publisher(c.KEY_FAULT)
        self.pub_tick = node.publisher(c.KEY_TICK)
        self.decoder = Decoder(track_seq=False)  # the bridge watches the link's sequence
        self.fast_frames = 0  # commands read without the decoder
        # lockstep, per control period: from the sample out to its answer in (the flight
        # software's step and two hops), and from the answer to the next sample out (ours)
        self.wait, self.work = Spread(), Spread()
        self.counters = {"answers": 0, "dropped_stale_answers": 0, "dropped_future_answers": 0,
                         "dropped_missing_answers": 0, "dropped_bad_commands": 0,
                         "imu_dropped_by_fault": 0, "dropped_bad_messages": 0}
        self.rejected = Rejections()  # payloads of no use, by key (bridge.wire.screen)
        self.stop_reason: str | None = None
        node.on_peer_lost(self._peer_lost)

    # events that must interrupt a blocking wait ------------------------------------------------

    def interrupt(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
        self.node.wake(c.KEY_FSW_MAVLINK)

    def _peer_lost(self, peer: str) -> None:
        if peer in self.peers:
            self.interrupt(f"error: {peer} went away")

    # ------------------------------------------------------------------------------------------

    def _publish(self):
        """Publish the sample of now (None if a fault drops it), the truth, the fault and
        vehicle events."""
        plant = self.plant
        for ev in plant.update_faults():
            self.pub_fault.put(ev.encode(), attachment=c.stamp(ev.t_ns, ev.seq))
        for ev in plant.events():
            self.pub_event.put(ev.encode(), attachment=c.stamp(ev.t_ns, ev.seq))
        sample = plant.sample()
        if sample is not None:
            self.pub_sample.put(sample.encode(), attachment=c.stamp(sample.t_ns, sample.seq))
        else:
            self.counters["imu_dropped_by_fault"] += 1
        self._publish_truth()
        return sample

    def _publish_truth(self) -> None:
        truth = self.plant.truth()
        self.pub_truth.put(truth.encode(), attachment=c.stamp(truth.t_ns, truth.seq))

    def _commands(self, payload: bytes, expected_us: int | None) -> tuple | None:
        """The actuator commands in a MAVLink payload; with expected_us, only the answer to
        that sample. A command for another number of actuators is counted and dropped. The
        first frame is the command: read directly when it is a whole, good one (the hot
        path), else by the full decoder, which counts what is wrong with it."""
        cmd = fin_frame_of(payload[:frame_size(payload)])
        if cmd is not None:
            self.fast_frames += 1
            return self._accept(cmd, expected_us)
        out = None
        for msg in self.decoder.feed_first(payload):
            cmd = fin_command_of(msg)
            if cmd is not None:
                out = self._accept(cmd, expected_us)
        return out

    def _accept(self, cmd: tuple, expected_us: int | None) -> tuple | None:
        """One fin command: applied when it answers the sample (or any, in real time), else
        counted by why not; a non-finite value never reaches an actuator."""
        t_us, values = cmd
        if len(values) != self.n_actuators or not all(map(math.isfinite, values)):
            self.counters["dropped_bad_commands"] += 1
        elif expected_us is None or t_us == expected_us:
            self.counters["answers"] += 1
            return tuple(values)
        elif t_us < expected_us:
            self.counters["dropped_stale_answers"] += 1
        else:
            self.counters["dropped_future_answers"] += 1
        return None

    def _answer(self, msg, payload: bytes, expected_us: int | None) -> tuple | None:
        """``_commands`` of a message of the flight software's key; one that is not of the
        contract's form (no stamp, not whole frames, a bad command) is counted as rejected.
        The frames are checked only when no command came of it: the hot path of a good
        answer (its first frame, a fin command) costs one attachment check more."""
        if stamp_of(msg.attachment) is None:
            self.counters["dropped_bad_messages"] += 1
            self.rejected(c.KEY_FSW_MAVLINK)
            return None
        bad = self.counters["dropped_bad_commands"]
        got = self._commands(payload, expected_us)
        if got is None and (bad != self.counters["dropped_bad_commands"]
                            or not whole_frames(payload)):
            self.rejected(c.KEY_FSW_MAVLINK)
        return got

    def run_lockstep(self) -> str:
        plant, t = self.plant, self.sc.timing
        steps = t.imu_period_ns // t.physics_step_ns
        ctl = t.control_period_ns
        watchdog = Watchdog(t.answer_timeout_s, lambda: self.interrupt(
            f"error: no fin command within {t.answer_timeout_s:g} s (answer_timeout_s)"))
        cmds = (0.0,) * self.n_actuators
        clock = time.perf_counter
        wait, work = self.wait, self.work
        t_answered = clock()
        try:
            while True:
                sample = self._publish()
                if plant.t_ns % ctl == 0:
                    t_asked = clock()
                    work.add(t_asked - t_answered)
                    if sample is None:  # lost to a fault: the flight software's timer still fires
                        tick = c.ClockTick(seq=plant.sample_seq - 1, t_ns=plant.t_ns)
                        self.pub_tick.put(tick.encode(), attachment=c.stamp(tick.t_ns, tick.seq))
                    expected_us = plant.t_ns // 1000
                    got = None
                    while got is None:
                        msg = self.answers.recv()
                        payload = msg.payload.to_bytes()
                        if payload == b"":
                            if self.stop_reason:
                                self.counters["dropped_missing_answers"] += 1
                                return self.stop_reason
                            continue
                        got = self._answer(msg, payload, expected_us)
                    t_answered = clock()
                    wait.add(t_answered - t_asked)
                    cmds = got
                    watchdog.kick()
                plant.advance(cmds, steps)
                reason = plant.ended(self.until)
                if reason or self.stop_reason:
                    self._publish_truth()
                    return reason or self.stop_reason
        finally:
            watchdog.stop()

    def run_realtime(self) -> str:
        plant, t = self.plant, self.sc.timing
        steps = t.imu_period_ns // t.physics_step_ns
        lateness = Spread()  # constant memory, however long the flight
        cmds = (0.0,) * self.n_actuators
        self._publish()
        t0 = time.perf_counter()
        while True:
            while (msg := self.answers.try_recv()) is not None:
                payload = msg.payload.to_bytes()
                if payload:
                    got = self._answer(msg, payload, None)
                    if got is not None:
                        cmds = got
            if self.stop_reason:
                reason = self.stop_reason
                break
            plant.advance(cmds, steps)
            reason = plant.ended(self.until)
            if reason:
                break
            deadline = t0 + plant.t_ns * 1e-9
            now = time.perf_counter()
            if deadline > now:
                time.sleep(deadline - now)
            lateness.add(time.perf_counter() - deadline)
            self._publish()
        self._publish_truth()
        if lateness.count:
            self.pacing = {
                "publish_lateness_median_s": lateness.median,
                "publish_lateness_p99_s": lateness.p99,
                "publish_lateness_max_s": lateness.max,
            }
        return reason

    def run(self) -> int:
        self.pacing: dict[str, float] = {}
        t_wall, cpu = time.perf_counter(), CpuMeter()
        reason = self.run_lockstep() if self.mode == "lockstep" else self.run_realtime()
        wall = time.perf_counter() - t_wall
        self.pacing.update(cpu.summary("loop"))
        st = self.decoder.stats
        counters = dict(self.counters, mavlink_frames=st.frames + self.fast_frames,
                        dropped_bad_frames=st.bad_frames, **self.rejected.counters())
        report = c.NodeReport(
            node=c.NODE_PLANT, pid=pid(), reason=reason, sim_time_s=self.plant.t_ns * 1e-9,
            wall_time_s=wall, steps=self.plant.sample_seq, counters=counters,
            stats=dict(self.pacing, **self.wait.summary("lockstep_wait"),
                       **self.work.summary("lockstep_work"), **self.plant.stats()),
        )
        self.pub_report.put(report.encode(), attachment=c.stamp(self.plant.t_ns, 0))
        print(f"plant-server: {reason} at {report.sim_time_s:.2f} s simulated, "
              f"{wall:.2f} s wall ({report.sim_time_s / max(wall, 1e-9):.1f}x real time)",
              file=sys.stderr)
        return 1 if reason.startswith("error") else 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="plant-server", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="vanguard", help="scenario name or TOML file")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--until", default=None, metavar="END",
                   help="end of flight, one of the vehicle's (default: the scenario's)")
    p.add_argument("--imu-rate", type=int, default=None, metavar="HZ",
                   help="IMU sample rate (default: the scenario's)")
    p.add_argument("--max-time", type=float, default=None, metavar="S",
                   help="stop the flight after this much simulated time")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, TARGET:KIND@START[+DURATION][=VALUE], e.g. "
                        "gyro:stuck@5.0 (repeatable; adds to the scenario's [[faults]])")
    add_link_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    Signals.block()
    args = build_parser().parse_args(argv)
    try:
        faults = tuple(scn.parse_fault(f) for f in args.fault)
        sc = scn.with_overrides(scn.load(args.scenario), faults=faults, until=args.until,
                                imu_rate_hz=args.imu_rate, max_time_s=args.max_time)
    except scn.ScenarioError as exc:
        print(f"plant-server: {exc}", file=sys.stderr)
        return 2
    try:
        with Node(c.NODE_PLANT, args.listen, args.connect, args.zenoh_config) as node:
            flight = Flight(node, sc, args.mode, args.wait_for)
            Signals(lambda sig: (flight.interrupt(f"error: stopped by signal {sig}"),
                                 node.interrupt(f"stopped by signal {sig}")))
            node.announce()
            node.wait_for(args.wait_for, args.startup_timeout)
            code = flight.run()
            # Stay until the others have left, so the report surely reached them.
            node.wait_gone(args.wait_for, timeout_s=5.0)
            return code
    except LinkError as exc:
        print(f"plant-server: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
