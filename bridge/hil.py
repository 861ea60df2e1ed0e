"""Hardware in the loop, and any flight software over a MAVLink line: the bridge's side.

With ``arc-bridge --hil LINE`` (a serial ``DEVICE[:BAUD]``, or a socket: ``udpin:``,
``udpout:``, ``tcpin:``, ``tcp:``, ``bridge.hil_line``) the bridge stands where the flight
software's Zenoh link was. Each sample of the plant goes down the line as its vehicle carries it
(``VehicleSpec.hil_encode``: the rocket's as HIL_SENSOR, body axes FRD, rad/s, m/s^2, hPa,
the pitot's differential pressure for a gain schedule; ``time_usec`` = the sample's simulated
time), and the flight computer's frames come back up through ``bridge.wire.ingress.Inbound``
(HEARTBEAT, ACTUATOR_OUTPUT_STATUS, SERVO_OUTPUT_RAW, STATUSTEXT, ATTITUDE, PARAM_VALUE,
NAMED_VALUE_INT, from system 1 component 1 only). Accepted frames are published on
``arc/fsw/mavlink``, where the plant takes its commands from and the recorder logs them,
exactly as the flight software's own.

The link is measured, not assumed:

- latency: wall time from writing a control-period sample to reading the
  ACTUATOR_OUTPUT_STATUS whose ``time_usec`` names it (median, p99, max);
- losses up: samples answered by no command (``dropped_hil_missing_commands``) and frames the
  flight computer's sequence numbers say were lost (``dropped_hil_seq_gaps``), bad frames;
  answers that came only after the next control period's sample had gone down
  (``hil_late_commands``: in real time they missed their period);
- losses down: what the flight computer counted (its sequence gaps, lost samples), sent back
  at the end as NAMED_VALUE_INT and reported as ``hil_peer_*``.

The bridge sends its own HEARTBEAT down the line once a second of the wall clock (``beat``),
so a flight software that listens on UDP learns where to answer, and can tell the simulator
is there. In lockstep the plant waits for the command that answers each control-period sample,
as over Zenoh; a period whose sample a fault lost (the plant's ``ClockTick``) is waited for
too (``expect``), and answered by the flight computer's own stale-sensor timer. That answer
may come before the bridge has seen the tick (the timer runs on the flight computer's wall
clock, the tick reaches the bridge through the plant): a command for a period ahead of every
one sent is kept until the period is known, and is the tick's answer, or, when the period's
sample does come, an unmatched command, dropped.

Heartbeat loss: no HEARTBEAT from the flight computer for ``heartbeat_timeout_s`` is a
failsafe. The bridge publishes a neutral fin command at once and at every control period after
it, ignores the flight computer's commands until its heartbeat is back, and says so (a
STATUSTEXT to the ground station and a ``LinkEvent``). In lockstep the neutral command is the
answer the plant waits for, so a flight computer that stopped altogether (its heartbeat gone)
flies on to the end with neutral fins, as in real time; one whose heartbeat goes on but whose
answer does not come ends the run with the plant's ``answer_timeout_s`` error.

A flight ends with a STATUSTEXT ``END_TEXT`` down the line; the flight computer answers with
its counters and stops.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from bridge.hil_line import Line, SerialLine, open_line
from bridge.wire.hil_protocol import (
    BRIDGE_COMPONENT,
    END_TEXT,
    HEARTBEAT_PERIOD_S,
    PEER_DONE,
    PEER_LOSSES,
    parse_link,
)
from bridge.wire.ingress import HIL_FROM_FLIGHT_COMPUTER, Inbound, LinkCounts
from bridge.wire.mavlink import Encoder, fin_command_of, mavlink2
from bridge.wire.pacing import Spread
from bridge.wire.vehicle import sample_vector, vector_sample

FIN_COMMANDS = ("ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW")
EARLY_PERIODS = 8  # how far ahead of the newest period a command is kept for a tick to come


class HilLink:
    """The bridge's end of the HIL line (see the module docstring).

    ``publish(payload, t_ns)`` puts frames on ``arc/fsw/mavlink`` (called from the reader
    thread and from the main loop). The main loop calls ``send_sample`` for every IMU sample,
    ``expect`` for every clock tick, and ``beat`` and ``check`` often; everything else happens
    on the reader thread.
    """

    def __init__(self, link: str, sc, heartbeat_timeout_s: float,
                 publish: Callable[[bytes, int], None], signing_key: bytes | None = None):
        self.sc, self.spec = sc, sc.vehicle_spec
        self.sample_type = self.spec.sample
        control_period_ns = sc.timing.control_period_ns
        self.limits = [a.limit for a in self.spec.actuators(sc)]
        self.control_period_ns = control_period_ns
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.publish = publish
        link_spec = parse_link(link)
        # what goes down the line; with a key, signed, and only signed frames come up
        self.encoder = Encoder(component_id=BRIDGE_COMPONENT, signing_key=signing_key)
        self.inbound = Inbound(HIL_FROM_FLIGHT_COMPUTER, sources=[(1, 1)],
                               signing_key=signing_key,
                               datagrams=link_spec.kind in ("udpin", "udpout"))
        self._lock = threading.Lock()
        self.sent_at: dict[int, float] = {}  # time_usec of unanswered control samples
        self.latencies = Spread()  # sample written to its answer read [s]
        self.last_heartbeat: float | None = None
        self.failsafe = False
        self.last_t_ns = 0
        self.newest_control_us = -1  # the last control period sent (or ticked) down the line
        self._early: dict[int, bytes] = {}  # commands for periods ahead of it, by time_usec
        self._early_dropped = 0  # of them, those a sample of their period made unmatched
        self.next_beat = 0.0
        self.peer: dict[str, int] = {}
        self.peer_done = threading.Event()
        self.counters = {"hil_samples_sent": 0, "hil_commands": 0, "hil_heartbeats": 0,
                         "hil_unmatched_commands": 0, "hil_duplicate_commands": 0,
                         "hil_commands_ignored": 0, "hil_heartbeat_losses": 0,
                         "hil_neutral_commands": 0, "hil_late_commands": 0,
                         "hil_timer_periods": 0, "hil_heartbeats_sent": 0}
        self._answered: set[int] = set()
        self._skipping = False
        self._pub_lock = threading.Lock()  # the failsafe flag and every fin command published
        self.line: Line = open_line(link_spec, self._on_bytes, name="hil")

    @property
    def sample_bytes(self) -> int:
        """Bytes of one sample on the line (MAVLink 2 drops a payload's trailing zeros: the
        size of a sample of ones is the size that counts)."""
        n = len(sample_vector(vector_sample(self.sample_type, 0, 0, [1.0] * 64)))
        one = vector_sample(self.sample_type, 1, 1000, [1.0] * n)
        return len(self.spec.hil_encode(one, self.sc, Encoder()))

    @property
    def command_bytes(self) -> int:
        """Bytes of one command on the line."""
        return len(Encoder().actuator_command(1, [1.0] * len(self.limits), self.limits))

    # --- main loop ------------------------------------------------------------------------

    def send_sample(self, sample) -> bytes:
        """Write one sample down the line; returns the frame (for the log)."""
        t_us = sample.t_ns // 1000
        frame = self.spec.hil_encode(sample, self.sc, self.encoder)
        control = sample.t_ns % self.control_period_ns == 0
        if control:
            with self._lock:
                self.sent_at[t_us] = time.perf_counter()
                self._new_period(t_us)
                if self._early.pop(t_us, None) is not None:  # a timer's, before the sample
                    self._early_dropped += 1
        self.line.write(frame)
        self.counters["hil_samples_sent"] += 1
        self.last_t_ns = sample.t_ns
        if control and self.failsafe:
            with self._pub_lock:
                self._neutral(sample.t_ns)
        return frame

    def expect(self, t_ns: int) -> None:
        """A control period whose sample a fault lost (lockstep's ``ClockTick``): nothing goes
        down the line, and the flight computer's stale-sensor timer answers it, with the
        period's ``time_usec``, which the plant waits for."""
        if t_ns % self.control_period_ns:
            return
        t_us = t_ns // 1000
        with self._lock:
            self._new_period(t_us)
            early = self._early.pop(t_us, None)
            if early is None:
                self.sent_at[t_us] = time.perf_counter()
            else:  # the timer was quicker than the tick
                self._answered.add(t_us)
                self.latencies.add(0.0)
                self.counters["hil_commands"] += 1
        self.counters["hil_timer_periods"] += 1
        self.last_t_ns = max(self.last_t_ns, t_ns)
        with self._pub_lock:
            if self.failsafe:
                self._neutral(t_ns)
                self.counters["hil_commands_ignored"] += early is not None
            elif early is not None:
                self.publish(early, t_ns)

    def _new_period(self, t_us: int) -> None:
        """The newest control period down the line; commands kept for periods before it now
        answer nothing. The caller holds ``_lock``."""
        self.newest_control_us = t_us
        for old in [k for k in self._early if k < t_us]:
            del self._early[old]
            self._early_dropped += 1

    def beat(self, now: float | None = None) -> None:
        """The bridge's HEARTBEAT down the line, once a second (not logged: it carries nothing
        of the flight), once the line has a peer to go to."""
        now = time.monotonic() if now is None else now
        if now < self.next_beat or not self.line.ready:
            return
        self.next_beat = max(self.next_beat + HEARTBEAT_PERIOD_S, now)
        self.line.write(self.encoder.heartbeat_as(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER))
        self.counters["hil_heartbeats_sent"] += 1

    def write(self, frames: bytes) -> None:
        """Other frames for the flight computer (ground-station commands)."""
        self.line.write(frames)

    def _neutral(self, t_ns: int) -> None:
        """Publish neutral fins; the caller holds ``_pub_lock``."""
        cmd = self.encoder.actuator_command(t_ns // 1000, [0.0] * len(self.limits),
                                            self.limits)
        self.publish(cmd, t_ns)
        self.counters["hil_neutral_commands"] += 1

    def check(self, now: float | None = None) -> tuple[str, bytes] | None:
        """Heartbeat watch; returns (LinkEvent kind, STATUSTEXT frame) on a change."""
        now = time.monotonic() if now is None else now
        hb = self.last_heartbeat
        lost = hb is None or now - hb > self.heartbeat_timeout_s
        if lost and not self.failsafe:
            with self._pub_lock:  # no command of the peer's is published after this one
                self.failsafe = True
                self._neutral(self.last_t_ns)
            self.counters["hil_heartbeat_losses"] += 1
            text = f"HIL heartbeat lost {self.heartbeat_timeout_s:g} s: fins neutral"
            return "heartbeat_lost", self.encoder.statustext(text)
        if not lost and self.failsafe:
            with self._pub_lock:
                self.failsafe = False
            return "heartbeat_back", self.encoder.statustext(
                "HIL heartbeat back: commands resumed", mavlink2.MAV_SEVERITY_INFO)
        return None

    def drop_counts(self) -> LinkCounts:
        """What the link received, dropped and lost so far, read under the reader thread's
        lock."""
        with self._lock:
            return self.inbound.link_counts()

    def wait_for_heartbeat(self, timeout_s: float,
                           stopped: Callable[[], bool] = lambda: False) -> bool:
        deadline = time.monotonic() + timeout_s
        while self.last_heartbeat is None:
            if time.monotonic() > deadline or stopped():
                return False
            self.beat()  # a flight software on udpin answers once the bridge has spoken
            time.sleep(0.02)
        return True

    def end(self, grace_s: float = 1.0, limit_s: float = 5.0) -> bytes:
        """Tell the flight computer the flight is over and wait for its counters; returns the
        frame sent. ``PEER_DONE`` comes behind every frame it sent before it (the line keeps
        order), so once it is here every answer has been counted. A flight computer whose
        heartbeat is alive is waited for (at most ``limit_s``: a loaded machine may take a
        while to answer); one whose heartbeat is lost gets ``grace_s``."""
        frame = self.encoder.statustext(END_TEXT, mavlink2.MAV_SEVERITY_NOTICE)
        self.line.write(frame)
        start = time.monotonic()
        while not self.peer_done.is_set():
            now = time.monotonic()
            hb = self.last_heartbeat
            alive = hb is not None and now - hb <= self.heartbeat_timeout_s
            if now - start > (limit_s if alive else grace_s):
                break
            time.sleep(0.01)
        return frame

    # --- reader thread ----------------------------------------------------------------------

    def _on_bytes(self, data: bytes) -> None:
        now = time.perf_counter()
        groups: list[tuple[int, list[tuple[str, bytes]]]] = []
        skipping = self._skipping  # SERVO_OUTPUT_RAW goes with the command before it
        with self._lock:
            accepted = self.inbound.feed(data)
        for msg, frame in accepted:
            kind = msg.get_type()
            t_ns = self.last_t_ns
            if kind == "HEARTBEAT":
                self.last_heartbeat = time.monotonic()
                self.counters["hil_heartbeats"] += 1
            elif kind == "NAMED_VALUE_INT":
                name = msg.name if isinstance(msg.name, str) else msg.name.decode()
                name = name.split("\x00", 1)[0]
                if name == PEER_DONE:
                    self.peer_done.set()
                else:
                    self.peer[name] = msg.value
            cmd = fin_command_of(msg)
            if cmd is not None:
                t_us = cmd[0]
                t_ns = t_us * 1000
                with self._lock:
                    sent = self.sent_at.pop(t_us, None)
                    newest = self.newest_control_us
                    early = sent is None and newest < t_us <= newest + EARLY_PERIODS * (
                        self.control_period_ns // 1000)
                    if early:  # perhaps a lost sample's answer, quicker than its tick
                        # a second for the same period (the timer named it again after a
                        # late sample): the one it replaces answers nothing
                        self._early_dropped += t_us in self._early
                        self._early[t_us] = frame
                    elif sent is not None:
                        self.counters["hil_commands"] += 1  # expect() counts them too
                if early:
                    skipping = True
                    continue
                if sent is not None:
                    self.latencies.add(now - sent)
                    self._answered.add(t_us)
                    if t_us < self.newest_control_us:  # a later period had gone down first
                        self.counters["hil_late_commands"] += 1
                elif t_us in self._answered:
                    self.counters["hil_duplicate_commands"] += 1
                    skipping = True  # already applied
                    continue
                else:
                    # answers no sample of this flight (a stale or a forged one): never
                    # reaches the fins
                    self.counters["hil_unmatched_commands"] += 1
                    skipping = True
                    continue
                skipping = False
            elif kind == "SERVO_OUTPUT_RAW" and skipping:
                continue
            if cmd is not None or not groups:  # a command starts a payload of its own
                groups.append((t_ns, []))
            groups[-1][1].append((kind, frame))
        self._skipping = skipping
        with self._pub_lock:  # decided and published together: the failsafe cannot slip
            for t_ns, frames in groups:
                if self.failsafe:
                    n = sum(k == "ACTUATOR_OUTPUT_STATUS" for k, _ in frames)
                    self.counters["hil_commands_ignored"] += n
                    frames = [(k, f) for k, f in frames if k not in FIN_COMMANDS]
                if frames:
                    self.publish(b"".join(f for _, f in frames), t_ns)

    # --- the end ------------------------------------------------------------------------------

    def report(self) -> tuple[dict[str, int], dict[str, float]]:
        with self._lock:
            k = self.inbound.counters
            missing = len(self.sent_at)
            unmatched = self._early_dropped + len(self._early)
        counters = dict(self.counters)
        counters["hil_unmatched_commands"] += unmatched
        for name, v in k.items():  # what the line brought up, by Ingress's causes
            counters["hil_frames" if name == "accepted" else
                     f"dropped_hil_{name[8:]}" if name.startswith("dropped_") else
                     f"hil_{name}"] = v
        counters.update(
            dropped_hil_missing_commands=missing,
            hil_bytes_out=self.line.bytes_out, hil_bytes_in=self.line.bytes_in,
            dropped_hil_write_timeouts=self.line.write_timeouts,
            dropped_hil_write_queue_full=self.line.queue_full, **self.line.counters())
        for name, v in self.peer.items():
            drop = name in PEER_LOSSES
            counters[f"dropped_hil_peer_{name}" if drop else f"hil_peer_{name}"] = v
        lat = self.latencies
        stats = ({"hil_latency_median_s": lat.median, "hil_latency_p99_s": lat.p99,
                  "hil_latency_max_s": lat.max} if lat.count else {})
        if isinstance(self.line, SerialLine):
            stats["hil_baud"] = float(self.line.baud)
        return counters, stats

    def close(self) -> None:
        self.line.close()
