"""``flightsw --serial DEVICE[:BAUD]``: the flight software as the flight computer runs it in
hardware in the loop, with nothing but a serial MAVLink line to the world.

Sensors come in as the vehicle carries its samples on a MAVLink line (the rocket's as
HIL_SENSOR, body axes, SI units; ``VehicleSpec.hil_decode`` turns each back into the
scenario's sensor units and axes), so the loop is exactly ``flightsw.core.control_step`` with
the law's one conversion. The loop runs when a control-period sample arrives,
as a flight computer's rate loop runs on its gyro's data-ready, and answers at once with the
usual ACTUATOR_OUTPUT_STATUS (``time_usec`` = the sample's time) and SERVO_OUTPUT_RAW, plus
ATTITUDE at 25 Hz; a timer stands in for a sample that does not come by 1.5 periods after the
last one's, so the stale-gyro failsafe acts as on the vehicle. HEARTBEAT goes out at 1 Hz by
the wall clock from the start, which is what the bridge waits for before the flight begins.
The parameter protocol, commands and FTP are answered as over Zenoh (``flightsw.params``,
``flightsw.gcs_services``).

It ends on its own: on the bridge's end-of-flight STATUSTEXT (``bridge.hil.END_TEXT``), after
which it sends its counters as NAMED_VALUE_INT (the bridge reports them as ``hil_peer_*``)
and prints them as JSON on stdout; or, as an error, when no sensor data has come for
``--data-timeout`` seconds after the flight started, or none at all within
``--startup-timeout``.
"""

from __future__ import annotations

import json
import select
import sys
import time

from bridge.wire import contract as c
from bridge.wire import scenario as scn
from bridge.wire.hil_protocol import END_TEXT, PEER_DONE, open_serial, parse_device
from bridge.wire.ingress import HIL_TO_FLIGHT_COMPUTER, Inbound
from bridge.wire.mavlink import Encoder
from flightsw.core import (
    control_step,
    initial_state,
    is_control_sample,
    law_options,
    make_config,
    sample_order,
)
from flightsw.gcs_services import SERVICE_TYPES, Services
from flightsw.outbound import Outbound
from flightsw.params import ParamServer

STALE_FACTOR = 1.5  # a sample later than this many periods after the last one is missing


def sample_time(time_usec: int, imu_period_ns: int) -> tuple[int, int]:
    """(seq, t_ns) of the sample a HIL_SENSOR's ``time_usec`` names. The bridge sends the
    sample's time cut to whole microseconds, which loses the fraction of a period that is not
    (640 Hz: 1562.5 us), so the time is rebuilt from the nearest whole sample: the sequence
    check and the control-period test then see the sample's own time, as over Zenoh."""
    seq = (2 * time_usec * 1000 + imu_period_ns) // (2 * imu_period_ns)  # round, in integers
    return seq, seq * imu_period_ns


class SerialFlightComputer:
    def __init__(self, device: str, baud: int, sc: scn.Scenario, controller: str | None,
                 anti_windup: str, fin_deg: float | None, data_timeout_s: float,
                 startup_timeout_s: float, signing_key: bytes | None = None):

        self.sc = sc
        self.cfg = make_config(sc, controller, **law_options(anti_windup, fin_deg))
        self.state = initial_state(self.cfg)
        self.spec = sc.vehicle_spec
        self.imu_period_ns = sc.timing.imu_period_ns
        self.encoder = Encoder(signing_key=signing_key)
        self.inbound = Inbound(HIL_TO_FLIGHT_COMPUTER, signing_key=signing_key)
        self.params = ParamServer(self.cfg, self.encoder)
        self.services = Services(self.encoder)
        self.out = Outbound(sc, self.cfg, self.encoder)
        self.data_timeout_s, self.startup_timeout_s = data_timeout_s, startup_timeout_s
        self.port = open_serial(device, baud, write_timeout_s=0.05)
        self.device = device
        self.last_seq = -1
        self.counters = {"samples": 0, "lost": 0, "dup": 0, "ooo": 0, "steps": 0,
                         "timer_steps": 0,
                         "write_fails": 0, "param_sets": 0}
        self.changes: list[c.ParamChange] = []
        self.last_cycle_t_ns: int | None = None
        self.deadline: float | None = None  # wall time by which the next sample is due
        self.stop_reason: str | None = None

    def write(self, frames: bytes) -> None:
        import serial

        try:
            self.port.write(frames)
        except (serial.SerialException, OSError):
            self.counters["write_fails"] += 1

    # --- one cycle --------------------------------------------------------------------------

    def cycle(self, sample, t_ns: int) -> None:
        self.state, outputs, info, status = control_step(self.cfg, self.state, sample, t_ns)
        out = self.out
        frames = out.command(t_ns, outputs)
        frames += out.rest(self.cfg, self.state, info, status, heartbeat_due=False,
                           extra=self.params.stream(self.cfg, self.state))
        for text in out.events:
            print(f"flightsw: {text} at {t_ns * 1e-9:.2f} s", file=sys.stderr)
        out.events.clear()
        self.write(frames)
        self.counters["steps"] += 1
        self.last_cycle_t_ns = t_ns
        period = self.cfg.control_period_ns * 1e-9
        if sample is not None:
            self.deadline = time.monotonic() + STALE_FACTOR * period
        else:
            self.deadline += period

    def on_sample(self, msg) -> None:
        seq, t_ns = sample_time(msg.time_usec, self.imu_period_ns)
        self.counters["samples"] += 1
        order, lost = sample_order(self.last_seq, seq)
        if order != "new":
            self.counters["dup" if order == "duplicate" else "ooo"] += 1
            return
        self.counters["lost"] += lost
        self.last_seq = seq
        sample = self.spec.hil_decode(msg, self.sc, seq, t_ns)
        if is_control_sample(self.cfg, sample):
            self.cycle(sample, t_ns)

    def on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind in self.spec.hil_types:
            self.on_sample(msg)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            if text.rstrip("\x00") == END_TEXT:
                self.stop_reason = "flight_over"
        elif kind in SERVICE_TYPES:
            self.write(self.services.handle(msg))
        elif kind.startswith("PARAM_"):
            self.cfg, self.state, frames, changes = self.params.handle(
                msg, self.cfg, self.state, self.last_cycle_t_ns or 0)
            self.write(frames)
            for ch in changes:
                self.changes.append(ch)
                self.counters["param_sets"] += 1
                print(f"flightsw: {ch.name} {ch.old:g} -> {ch.new:g}"
                      + (f" (refused: {ch.reason})" if ch.reason else ""), file=sys.stderr)

    # --- the loop ---------------------------------------------------------------------------

    def run(self) -> str:
        fd = self.port.fileno()
        t0 = time.monotonic()
        next_hb = t0
        last_data = None
        while self.stop_reason is None:
            now = time.monotonic()
            if now >= next_hb:
                self.write(self.out.heartbeat())
                next_hb = max(next_hb + 1.0, now)
            waits = [next_hb - now, 0.1]
            if self.deadline is not None:
                waits.append(self.deadline - now)
            ready, _, _ = select.select([fd], [], [], max(0.0, min(waits)))
            if ready:
                try:
                    data = self.port.read(self.port.in_waiting or 1)
                except Exception as exc:  # pyserial: the device went away
                    return f"error: serial device {self.device}: {exc}"
                if data:
                    before = self.counters["samples"]
                    for msg, _ in self.inbound.feed(data):
                        self.on_message(msg)
                    if self.counters["samples"] != before:
                        last_data = time.monotonic()
            now = time.monotonic()
            if self.deadline is not None and now >= self.deadline and self.stop_reason is None:
                # the timer fires without a sample: the loop runs on, towards the failsafe
                self.counters["timer_steps"] += 1
                self.cycle(None, self.last_cycle_t_ns + self.cfg.control_period_ns)
            if last_data is None:
                if now - t0 > self.startup_timeout_s:
                    return f"error: no sensor data on {self.device} within " \
                           f"{self.startup_timeout_s:g} s"
            elif now - last_data > self.data_timeout_s:
                return f"error: no sensor data on {self.device} for {self.data_timeout_s:g} s"
        return self.stop_reason

    def report(self, reason: str) -> dict:
        k = self.inbound.counters
        counters = dict(self.counters, failsafes=self.out.counters["failsafes"],
                        heartbeats=self.out.counters["heartbeats"],
                        seq_gaps=k["dropped_seq_gaps"],
                        bad_frames=self.inbound.bad_frames,
                        not_accepted=k["dropped_not_accepted_type"],
                        unsigned=k["dropped_unsigned"],
                        bad_signature=k["dropped_bad_signature"],
                        replayed=k["dropped_replayed"], **self.params.counters,
                        **self.services.counters)
        return {"node": "flightsw", "device": self.device, "reason": reason,
                "sim_time_s": (self.last_cycle_t_ns or 0) * 1e-9, "counters": counters,
                "param_changes": [ch.to_dict() for ch in self.changes]}

    def send_report(self, report: dict) -> None:
        t_ms = (self.last_cycle_t_ns or 0) // 1_000_000
        names = ("samples", "lost", "dup", "ooo", "seq_gaps", "bad_frames", "steps",
                 "failsafes")
        frames = b"".join(self.encoder.named_value_int(t_ms, n, report["counters"][n])
                          for n in names)
        self.write(frames + self.encoder.named_value_int(t_ms, PEER_DONE, 0))
        try:
            self.port.flush()
        except Exception:
            pass

    def close(self) -> None:
        self.port.close()


def main(args) -> int:
    from bridge.wire.signing import SigningKeyError, load_signing_key

    try:
        key = load_signing_key(args.signing_key) if args.signing_key else None
    except SigningKeyError as exc:
        print(f"flightsw: {exc}", file=sys.stderr)
        return 2
    try:
        device, baud = parse_device(args.serial)
        sc = scn.with_overrides(scn.load(args.scenario), imu_rate_hz=args.imu_rate)
        fc = SerialFlightComputer(device, baud, sc, args.controller, args.anti_windup,
                                  args.fin_deg, args.data_timeout, args.startup_timeout, key)
    except (scn.ScenarioError, ValueError) as exc:  # HilError is a ValueError
        print(f"flightsw: {exc}", file=sys.stderr)
        return 2
    import signal

    def stop(sig, _frame):
        fc.stop_reason = f"error: stopped by signal {sig}"

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    print(f"flightsw: flying on {device} at {baud} baud", file=sys.stderr, flush=True)
    try:
        reason = fc.run()
        report = fc.report(reason)
        fc.send_report(report)
    finally:
        fc.close()
    print(json.dumps(report), flush=True)
    print(f"flightsw: {reason} after {report['counters']['steps']} steps", file=sys.stderr)
    return 1 if reason.startswith("error") else 0
