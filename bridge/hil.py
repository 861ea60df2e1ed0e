"""Hardware in the loop over a serial line: the bridge's side.

With ``arc-bridge --hil DEVICE[:BAUD]`` the bridge stands where the flight software's Zenoh
link was. Each IMU sample of the plant goes down the line as a MAVLink ``HIL_SENSOR``
(``imu_to_hil``: body axes FRD, rad/s, m/s^2, hPa, the pitot's differential pressure for a
gain schedule, ``time_usec`` = the sample's simulated time),
and the flight computer's frames come back up through ``bridge.wire.ingress.Inbound`` (HEARTBEAT,
ACTUATOR_OUTPUT_STATUS, SERVO_OUTPUT_RAW, STATUSTEXT, ATTITUDE, PARAM_VALUE, NAMED_VALUE_INT,
from system 1 component 1 only). Accepted frames are published on ``arc/fsw/mavlink``, where
the plant takes its fin command from and the recorder logs them, exactly as the flight
software's own.

The link is measured, not assumed:

- latency: wall time from writing a control-period sample to reading the
  ACTUATOR_OUTPUT_STATUS whose ``time_usec`` names it (median, p99, max);
- losses up: samples answered by no command (``dropped_hil_missing_commands``) and frames the
  flight computer's sequence numbers say were lost (``dropped_hil_seq_gaps``), bad frames;
- losses down: what the flight computer counted (its sequence gaps, lost samples), sent back
  at the end as NAMED_VALUE_INT and reported as ``hil_peer_*``.

Heartbeat loss: no HEARTBEAT from the flight computer for ``heartbeat_timeout_s`` is a
failsafe. The bridge publishes a neutral fin command at once and at every control period after
it, ignores the flight computer's commands until its heartbeat is back, and says so (a
STATUSTEXT to the ground station and a ``LinkEvent``).

A flight ends with a STATUSTEXT ``END_TEXT`` down the line; the flight computer answers with
its counters and stops.
"""

from __future__ import annotations

import queue
import select
import statistics
import threading
import time
from collections.abc import Callable

from bridge.wire import contract as c
from bridge.wire.hil_protocol import (
    BRIDGE_COMPONENT,
    END_TEXT,
    PEER_DONE,
    PEER_LOSSES,
    imu_to_hil,
    open_serial,
)
from bridge.wire.ingress import HIL_FROM_FLIGHT_COMPUTER, Inbound
from bridge.wire.mavlink import Encoder, fin_command_of, mavlink2

FIN_COMMANDS = ("ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW")


class SerialLine:
    """A serial port (pyserial) with a reader and a writer thread.

    ``write`` never waits: it queues the frames for the writer thread, and when the queue is
    full (a flight computer that stopped reading, a line slower than the traffic) the frames
    are dropped and counted, as bytes a UART's full buffer loses; the bridge's main loop never
    stalls on the port. Whatever was left in the port's input from an earlier session is
    discarded on opening, so a flight never acts on another flight's bytes."""

    QUEUE_FRAMES = 64  # about 0.3 s of the HIL traffic at 100 Hz

    def __init__(self, device: str, baud: int, on_bytes: Callable[[bytes], None],
                 write_timeout_s: float = 0.5, name: str = "serial"):
        self.port = open_serial(device, baud, write_timeout_s)
        self.device, self.baud = device, baud
        self.on_bytes = on_bytes
        self.bytes_in = self.bytes_out = self.write_timeouts = self.queue_full = 0
        self._stop = threading.Event()
        self._out: queue.Queue[bytes] = queue.Queue(maxsize=self.QUEUE_FRAMES)
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"{name}-reader")
        self._writer = threading.Thread(target=self._write_loop, daemon=True,
                                        name=f"{name}-writer")
        self._thread.start()
        self._writer.start()

    def write(self, data: bytes) -> bool:
        """Queue ``data`` for the line; False (and counted) when the queue is full."""
        try:
            self._out.put_nowait(data)
        except queue.Full:
            self.queue_full += 1
            return False
        return True

    def _write_loop(self) -> None:
        import serial

        while True:
            try:
                data = self._out.get(timeout=0.1)
            except queue.Empty:
                if self._stop.is_set():
                    return
                continue
            try:
                self.port.write(data)
            except (serial.SerialTimeoutException, serial.SerialException, OSError):
                self.write_timeouts += 1
                continue
            self.bytes_out += len(data)

    def flush(self, timeout_s: float = 1.0) -> None:
        """Wait (at most ``timeout_s``) until what was queued has gone to the port."""
        deadline = time.monotonic() + timeout_s
        while not self._out.empty() and time.monotonic() < deadline:
            time.sleep(0.005)

    def _run(self) -> None:
        fd = self.port.fileno()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([fd], [], [], 0.1)
                if not ready:
                    continue
                data = self.port.read(self.port.in_waiting or 1)
            except (OSError, ValueError, TypeError):
                if self._stop.wait(0.1):
                    return
                continue
            except Exception:  # pyserial: device gone (a pty whose other end closed)
                if self._stop.wait(0.1):
                    return
                continue
            if data:
                self.bytes_in += len(data)
                self.on_bytes(data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._writer.join(timeout=2.0)
        self.port.close()


def _quantiles(xs: list[float]) -> dict[str, float]:
    xs = sorted(xs)
    if not xs:
        return {}
    return {"median_s": statistics.median(xs), "p99_s": xs[int(0.99 * (len(xs) - 1))],
            "max_s": xs[-1]}


class HilLink:
    """The bridge's end of the HIL serial line (see the module docstring).

    ``publish(payload, t_ns)`` puts frames on ``arc/fsw/mavlink`` (called from the reader
    thread and from the main loop). The main loop calls ``send_sample`` for every IMU sample
    and ``check`` often; everything else happens on the reader thread.
    """

    def __init__(self, device: str, baud: int, sensors, control_period_ns: int,
                 n_fins: int, max_fin_rad: float, heartbeat_timeout_s: float,
                 publish: Callable[[bytes, int], None], signing_key: bytes | None = None):
        self.sensors = sensors
        self.control_period_ns = control_period_ns
        self.n_fins, self.max_fin_rad = n_fins, max_fin_rad
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.publish = publish
        # what goes down the line; with a key, signed, and only signed frames come up
        self.encoder = Encoder(component_id=BRIDGE_COMPONENT, signing_key=signing_key)
        self.inbound = Inbound(HIL_FROM_FLIGHT_COMPUTER, sources=[(1, 1)],
                               signing_key=signing_key)
        self._lock = threading.Lock()
        self.sent_at: dict[int, float] = {}  # time_usec of unanswered control samples
        self.latencies: list[float] = []
        self.last_heartbeat: float | None = None
        self.failsafe = False
        self.last_t_ns = 0
        self.peer: dict[str, int] = {}
        self.peer_done = threading.Event()
        self.counters = {"hil_samples_sent": 0, "hil_commands": 0, "hil_heartbeats": 0,
                         "hil_unmatched_commands": 0, "hil_duplicate_commands": 0,
                         "hil_commands_ignored": 0, "hil_heartbeat_losses": 0,
                         "hil_neutral_commands": 0}
        self._answered: set[int] = set()
        self._skipping = False
        self._pub_lock = threading.Lock()  # the failsafe flag and every fin command published
        self.line = SerialLine(device, baud, self._on_bytes, name="hil")

    # --- main loop ------------------------------------------------------------------------

    def send_sample(self, sample: c.ImuSample) -> bytes:
        """Write one sample as HIL_SENSOR; returns the frame (for the log)."""
        accel, gyro, p_hpa, alt, temp, dp_hpa = imu_to_hil(sample, self.sensors)
        t_us = sample.t_ns // 1000
        frame = self.encoder.hil_sensor(t_us, accel, gyro, p_hpa, alt, temp, dp_hpa)
        control = sample.t_ns % self.control_period_ns == 0
        if control:
            with self._lock:
                self.sent_at[t_us] = time.perf_counter()
        self.line.write(frame)
        self.counters["hil_samples_sent"] += 1
        self.last_t_ns = sample.t_ns
        if control and self.failsafe:
            with self._pub_lock:
                self._neutral(sample.t_ns)
        return frame

    def write(self, frames: bytes) -> None:
        """Other frames for the flight computer (ground-station commands)."""
        self.line.write(frames)

    def _neutral(self, t_ns: int) -> None:
        """Publish neutral fins; the caller holds ``_pub_lock``."""
        cmd = self.encoder.fin_command(t_ns // 1000, [0.0] * self.n_fins, self.max_fin_rad)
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

    def drop_counts(self) -> tuple[int, int]:
        """(frames dropped, frames accepted) so far, read under the reader thread's lock."""
        with self._lock:
            return self.inbound.dropped, self.inbound.counters["accepted"]

    def wait_for_heartbeat(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while self.last_heartbeat is None:
            if time.monotonic() > deadline:
                return False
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
                if sent is not None:
                    self.latencies.append(now - sent)
                    self.counters["hil_commands"] += 1
                    self._answered.add(t_us)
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
        counters = dict(self.counters)
        for name, v in k.items():  # what the line brought up, by Ingress's causes
            counters["hil_frames" if name == "accepted" else
                     f"dropped_hil_{name[8:]}" if name.startswith("dropped_") else
                     f"hil_{name}"] = v
        counters.update(
            dropped_hil_missing_commands=missing,
            hil_bytes_out=self.line.bytes_out, hil_bytes_in=self.line.bytes_in,
            dropped_hil_write_timeouts=self.line.write_timeouts,
            dropped_hil_write_queue_full=self.line.queue_full)
        for name, v in self.peer.items():
            drop = name in PEER_LOSSES
            counters[f"dropped_hil_peer_{name}" if drop else f"hil_peer_{name}"] = v
        stats = {f"hil_latency_{k}": v for k, v in _quantiles(self.latencies).items()}
        stats["hil_baud"] = float(self.line.baud)
        return counters, stats

    def close(self) -> None:
        self.line.close()
