"""The ``flightsw`` process: the scenario's control law behind Zenoh, its commands out as
MAVLink 2. The same for every vehicle: the sample type, the actuators and the HEARTBEAT's
vehicle type come from the vehicle's declarations, the law from ``[controller]``.

Lockstep (default): every IMU sample is checked for sequence (lost, duplicated, out of order:
counted, and duplicates and old samples dropped); on each sample that falls on the control
period the loop runs once and answers at once.

Realtime: the loop runs on its own absolute deadlines (``t0 + k * period``), takes the newest
sample that has arrived, and measures its own period error and missed deadlines, the way the
flight computer's loop would.

Either way HEARTBEAT (the vehicle's MAV_TYPE) goes out at 1 Hz, by simulated time in lockstep and by
the wall clock in real time, and ATTITUDE at 25 Hz of simulated time (``telemetry``).

Ground-station commands (the parameter protocol, ``params``) arrive on ``arc/gcs/mavlink``, as
the bridge accepted them. They are taken between two control steps, never waited for
(``try_recv``), right after a step's fin command is encoded: a change takes effect at the next
step, is published on ``arc/fsw/param``, and its PARAM_VALUE answer goes out behind the fin
command in the same payload (so the MAVLink sequence stays in order and lockstep's one payload
per step holds). A step handles at most ``params.GCS_FRAMES_PER_STEP`` of them and sends a
requested parameter list a few values at a time (``params.CommandQueue``), so no ground
station, however chatty, can make a step overrun its period.
Commands, MAVLink FTP and stream requests (``gcs_services``) come the same way, within the
same budget.
"""

from __future__ import annotations

import argparse
import sys
import time

from bridge.wire import contract as c
from bridge.wire import scenario as scn
from bridge.wire.ingress import GCS_COMMANDS, Inbound
from bridge.wire.mavlink import Encoder
from bridge.wire.pacing import CpuMeter, Spread
from bridge.wire.screen import Rejections, stamp_of, whole_frames
from bridge.wire.zenoh_link import LinkError, Node, Signals, add_link_args, pid
from flightsw.core import (
    control_step,
    initial_state,
    is_control_sample,
    law_options,
    make_config,
    sample_order,
)
from flightsw.gcs_services import Services
from flightsw.laws.pid import ANTI_WINDUP_MODES
from flightsw.outbound import HeartbeatClock, Outbound
from flightsw.params import CommandQueue, ParamServer


def ground_station_inbound() -> Inbound:
    """The filter of the ground-station frames the bridge publishes. Each payload holds whole
    frames (``whole_frames`` checks it), so each is read as a datagram: a frame is complete
    when its payload is. Read as a byte stream, a signed frame whose signature block holds an
    STX byte near its end (8 of 2,000 in a test) would wait for the bytes of the
    frame that might start there, until the next command arrived, maybe never."""
    return Inbound(GCS_COMMANDS, datagrams=True)


class FlightSoftware:
    def __init__(self, node: Node, sc: scn.Scenario, controller: str | None, anti_windup: str,
                 fin_deg: float | None = None, mode: str = "lockstep",
                 step_at_s: float | None = None):
        self.node, self.sc = node, sc
        self.cfg = make_config(sc, controller, **law_options(anti_windup, fin_deg, step_at_s))
        self.state = initial_state(self.cfg)
        self.topics = c.topics(sc)
        self.inbox = node.inbox(c.KEY_SENSORS)  # samples, and lockstep ticks for lost ones
        node.session.declare_subscriber(c.KEY_PLANT_REPORT, self._on_plant_report)
        self.mode = mode
        realtime = mode == "realtime"  # the fixed-rate loop never blocks on I/O
        self.pub_mav = node.publisher(c.KEY_FSW_MAVLINK, never_block=realtime)
        self.pub_control = node.publisher(c.KEY_FSW_CONTROL, never_block=realtime)
        self.pub_report = node.publisher(c.KEY_FSW_REPORT)
        # a parameter change is rare and a log without it cannot be re-flown: it may wait
        self.pub_param = node.publisher(c.KEY_FSW_PARAM)
        self.gcs_inbox = node.inbox(c.KEY_GCS_MAVLINK, capacity=256)
        self.gcs_in = ground_station_inbound()
        self.encoder = Encoder()
        self.params = ParamServer(self.cfg, self.encoder)
        self.services = Services(self.encoder)
        self.gcs = CommandQueue(self.params, self.gcs_in, services=self.services)
        self.out = Outbound(sc, self.cfg, self.encoder)
        self.last_seq = -1
        self.heartbeat_clock = HeartbeatClock()
        self.counters = {"samples": 0, "dropped_lost_samples": 0, "dropped_duplicate_samples": 0,
                         "dropped_out_of_order_samples": 0, "dropped_bad_samples": 0,
                         "invalid_samples": 0, "ticks": 0}
        self.stats: dict[str, float] = {}
        self.work = Spread()  # lockstep: from a sample in to its answer out
        # messages not of the contract's form, by key (bridge.wire.screen); those on the
        # sensor keys are dropped_bad_samples too, the others dropped_bad_messages
        self.rejected = Rejections()
        self.stop_reason: str | None = None
        node.on_peer_lost(lambda peer: self.interrupt(f"error: {peer} went away")
                          if peer == c.NODE_PLANT else None)

    def interrupt(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
        self.node.wake(self.topics.sample_key)  # the inbox's key expression covers it

    def _on_plant_report(self, sample) -> None:
        try:
            ok = (stamp_of(sample.attachment) is not None
                  and c.NodeReport.decode(sample.payload.to_bytes()).node == c.NODE_PLANT)
        except c.ContractError:
            ok = False
        if ok:
            self.interrupt("plant_report")
        else:  # from a Zenoh thread: the only one to count on this key
            self.rejected(c.KEY_PLANT_REPORT)

    def reject_sample(self, key: str) -> None:
        self.rejected(key)
        self.counters["dropped_bad_samples"] += 1

    # --- one sample, one cycle ------------------------------------------------------------

    def accept(self, payload: bytes):
        """Decode and sequence-check a sample; None for one that must not be used."""
        try:
            sample = self.topics.sample.decode(payload)
        except c.ContractError:
            self.reject_sample(self.topics.sample_key)
            return None
        self.counters["samples"] += 1
        order, lost = sample_order(self.last_seq, sample.seq)
        if order != "new":
            self.counters["dropped_duplicate_samples" if order == "duplicate"
                          else "dropped_out_of_order_samples"] += 1
            return None
        self.counters["dropped_lost_samples"] += lost
        self.last_seq = sample.seq
        return sample

    def ground_station(self, t_ns: int) -> bytes:
        """Handle the next few ground-station commands, after the step at ``t_ns``; the answers
        to send. The inbox is emptied every step (into the bounded ``CommandQueue``, which only
        splits the payloads), so the subscriber never backs up into Zenoh; only a few frames
        are decoded and answered."""
        while (msg := self.gcs_inbox.try_recv()) is not None:
            payload = msg.payload.to_bytes()
            if payload:
                if stamp_of(msg.attachment) is None or not whole_frames(payload):
                    self.rejected(c.KEY_GCS_MAVLINK)  # the bridge sends only whole frames
                else:
                    self.gcs.put(payload)
        self.cfg, self.state, out, changes = self.gcs.step(self.cfg, self.state, t_ns)
        for ch in changes:
            self.pub_param.put(ch.encode(), attachment=c.stamp(ch.t_ns, ch.seq))
            print(f"flightsw: {ch.name} {ch.old:g} -> {ch.new:g} at {t_ns * 1e-9:.2f} s"
                  + (f" (refused: {ch.reason})" if ch.reason else ""), file=sys.stderr)
        return out

    def cycle(self, sample, t_ns: int, heartbeat_due: bool) -> None:
        """One control period: ``sample`` is the newest sample, None when none came."""
        self.state, outputs, info, status = control_step(self.cfg, self.state, sample, t_ns)
        out = self.out
        frames = out.command(t_ns, outputs)
        # between this step and the next: what the ground station asked for takes effect at
        # the next step; the answers go out behind this step's command
        frames += out.rest(self.cfg, self.state, info, status, heartbeat_due,
                           extra=self.ground_station(t_ns))
        if out.events:
            for text in out.events:
                print(f"flightsw: {text} at {t_ns * 1e-9:.2f} s", file=sys.stderr)
            out.events.clear()
        stamp = c.stamp(t_ns, info.seq)
        self.pub_mav.put(frames, attachment=stamp)
        self.pub_control.put(info.encode(), attachment=stamp)

    # --- the two schedulers -------------------------------------------------------------------

    def run_lockstep(self) -> str:
        recv = self.inbox.recv
        cfg = self.cfg
        clock, work = time.perf_counter, self.work
        sample_key = self.topics.sample_key
        while True:
            msg = recv()
            t_got = clock()
            payload = msg.payload.to_bytes()
            if payload == b"":
                if self.stop_reason:
                    return self.stop_reason
                continue
            key = str(msg.key_expr)
            if stamp_of(msg.attachment) is None or key not in (c.KEY_TICK, sample_key):
                self.reject_sample(key)
                continue
            if key == c.KEY_TICK:  # the period's sample was lost
                try:
                    tick = c.ClockTick.decode(payload)
                except c.ContractError:
                    self.reject_sample(key)
                    continue
                self.counters["ticks"] += 1
                # the tick stands for a lost sample, and so does every seq since the last one
                lost = tick.seq - self.last_seq if self.last_seq >= 0 else 1
                self.counters["dropped_lost_samples"] += max(lost, 1)
                self.last_seq = max(self.last_seq, tick.seq)
                sample, t_ns = None, tick.t_ns
            else:
                sample = self.accept(payload)
                if sample is None or not is_control_sample(cfg, sample):
                    continue
                t_ns = sample.t_ns
            self.cycle(sample, t_ns, self.heartbeat_clock.due(t_ns))
            work.add(clock() - t_got)

    def run_realtime(self) -> str:
        period = self.cfg.control_period_ns * 1e-9
        errors = Spread()  # of the period; constant memory, however long the flight
        missed = stale = missing = overruns = stalls = 0
        longest_stall = 0.0
        cycle_times = Spread()
        newest = None
        used_seq = -1
        t0 = time.perf_counter()
        next_hb = t0
        prev_wake = None
        k = 0
        while self.stop_reason is None:
            k += 1
            deadline = t0 + k * period
            now = time.perf_counter()
            if deadline > now:
                time.sleep(deadline - now)
            wake = time.perf_counter()
            if prev_wake is not None:
                errors.add(abs(wake - prev_wake - period))
            prev_wake = wake
            late = wake - deadline
            stalled = False
            if late > period:  # one or more whole periods lost: count them and skip ahead
                skipped = int(late // period)
                missed += skipped
                k += skipped
                # longer than the failsafe lets a loop go without data (the process was
                # stopped, or starved of the CPU): it has not been in control
                stalled = skipped >= self.cfg.stale_periods
            while (msg := self.inbox.try_recv()) is not None:
                payload = msg.payload.to_bytes()
                if not payload:
                    continue
                key = str(msg.key_expr)
                if key != self.topics.sample_key or stamp_of(msg.attachment) is None:
                    self.reject_sample(key)  # in real time no tick is sent
                    continue
                sample = self.accept(payload)
                if sample is not None:
                    newest = sample
            if newest is None:
                continue  # the flight has not started
            if stalled:
                # what a loop that ran without data would have done: the periods without a
                # sample, flown through the core (so its own failsafe trips, and a replay of
                # the log, which has each of them, does the same); the next period resumes
                # from a fresh sample
                stalls += 1
                longest_stall = max(longest_stall, late)
                print(f"flightsw: loop stalled {late:.3f} s ({int(late // period)} periods "
                      f"missed) at {newest.t_ns * 1e-9:.2f} s", file=sys.stderr)
                due = wake >= next_hb
                if due:
                    next_hb += 1.0
                for i in range(self.cfg.stale_periods):
                    self.cycle(None, newest.t_ns, due and i == 0)
                stale += self.cfg.stale_periods
                continue
            fresh = newest.seq != used_seq
            missing = 0 if fresh else missing + 1
            stale += not fresh
            used_seq = newest.seq
            due = wake >= next_hb
            if due:
                next_hb += 1.0
            # the period's time, by the plant's clock: the newest sample's plus the periods since
            t_ns = newest.t_ns + missing * self.cfg.control_period_ns
            self.cycle(newest if fresh else None, t_ns, due)
            work = time.perf_counter() - wake
            cycle_times.add(work)
            if work > period:
                overruns += 1
        self.counters.update(missed_deadlines=missed, cycles_without_new_sample=stale,
                             overruns=overruns, stalls=stalls)
        if errors.count:
            self.stats = {
                "period_error_median_s": errors.median,
                "period_error_p99_s": errors.p99,
                "period_error_max_s": errors.max,
                "period_s": period,
                "longest_stall_s": longest_stall,
            }
        if cycle_times.count:
            self.stats["cycle_time_p99_s"] = cycle_times.p99
            self.stats["cycle_time_max_s"] = cycle_times.max
        return self.stop_reason

    def run(self) -> int:
        t_wall, cpu = time.perf_counter(), CpuMeter()
        reason = self.run_lockstep() if self.mode == "lockstep" else self.run_realtime()
        wall = time.perf_counter() - t_wall
        self.stats.update(cpu.summary("loop"))
        self.counters["invalid_samples"] = self.state.invalid_samples
        self.counters.update(self.params.counters, **self.gcs.counters,
                             **self.services.counters, **self.out.counters,
                             attitude_frames=self.out.attitude.sent)
        # the bridge already filtered these; its sequence gaps are the bridge's filtering
        self.counters.update(gcs_frames=self.gcs_in.counters["accepted"],
                             dropped_gcs_bad_frames=self.gcs_in.bad_frames)
        rejected = self.rejected.by_key
        self.counters["dropped_bad_messages"] = sum(
            n for k, n in rejected.items() if not k.startswith(c.KEY_SENSOR_PREFIX + "/"))
        self.counters.update(self.rejected.counters())
        report = c.NodeReport(
            node=c.NODE_FSW, pid=pid(), reason=reason,
            sim_time_s=max(self.state.last_t_ns, 0) * 1e-9, wall_time_s=wall,
            steps=self.state.steps, counters=self.counters,
            stats=dict(self.stats, **self.work.summary("lockstep_work")),
        )
        self.pub_report.put(report.encode(), attachment=c.stamp(max(self.state.last_t_ns, 0), 0))
        return 1 if reason.startswith("error") else 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="flightsw", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="vanguard", help="scenario name or TOML file")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--controller", default=None,
                   help="a controller of the scenario ([controllers.NAME]) or a preset of its "
                        "law (default: the scenario's [controller])")
    p.add_argument("--anti-windup", choices=ANTI_WINDUP_MODES, default="conditional")
    p.add_argument("--fin-deg", type=float, default=None, metavar="DEG",
                   help="with --controller open-loop: hold the fins at this deflection")
    p.add_argument("--step-at", type=float, default=None, metavar="S",
                   help="with --fin-deg: fins neutral until S seconds of simulated time")
    p.add_argument("--imu-rate", type=int, default=None, metavar="HZ")
    p.add_argument("--serial", default=None, metavar="DEVICE[:BAUD]",
                   help="fly as the HIL flight computer: sensors from, commands to, this "
                        "serial MAVLink line only, no Zenoh (baud default 230400)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="with --serial: accept only frames signed with the key in FILE and "
                        "sign what it sends (64 hex characters)")
    p.add_argument("--data-timeout", type=float, default=2.0, metavar="S",
                   help="with --serial: stop (as an error) when no sensor data has come for "
                        "this long after the flight started (default 2)")
    add_link_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.signing_key and not args.serial:  # the Zenoh flight has no MAVLink link to sign
        parser.error("--signing-key goes with --serial (over Zenoh the bridge signs: "
                     "arc-bridge --signing-key)")
    if args.step_at is not None and args.serial:
        parser.error("--step-at goes with the flight over Zenoh, not --serial")
    if args.serial:
        from flightsw.serial_link import main as serial_main

        return serial_main(args)
    Signals.block()
    try:
        sc = scn.with_overrides(scn.load(args.scenario), imu_rate_hz=args.imu_rate)
        make_config(sc, args.controller,
                    **law_options(args.anti_windup, args.fin_deg, args.step_at))
    except (scn.ScenarioError, ValueError) as exc:
        print(f"flightsw: {exc}", file=sys.stderr)
        return 2
    try:
        with Node(c.NODE_FSW, args.listen, args.connect, args.zenoh_config) as node:
            fsw = FlightSoftware(node, sc, args.controller, args.anti_windup, args.fin_deg,
                                 args.mode, args.step_at)
            Signals(lambda sig: (fsw.interrupt(f"error: stopped by signal {sig}"),
                                 node.interrupt(f"stopped by signal {sig}")))
            node.wait_for(args.wait_for, args.startup_timeout)
            node.announce()
            code = fsw.run()
            node.wait_gone([n for n in args.wait_for if n == c.NODE_BRIDGE], timeout_s=5.0)
            return code
    except LinkError as exc:
        print(f"flightsw: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
