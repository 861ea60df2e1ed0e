"""The bridge's MAVLink links to the outside: ``PeerLink`` runs one pymavlink connection (a
ground station over UDP, any connection string pymavlink takes) with a reader thread, and
``Decimator`` thins the flight's telemetry to the rates a ground station expects.

Rates (by the flight's simulated clock, so a lockstep flight that runs 25 times faster than
real time sends 25 times more per wall-clock second; the MCAP log keeps every frame):

===========================================  ==========
ATTITUDE                                     25 Hz (all the flight software sends)
ACTUATOR_OUTPUT_STATUS, SERVO_OUTPUT_RAW     10 Hz
HEARTBEAT, SYS_STATUS                        1 Hz
STATUSTEXT, PARAM_VALUE, everything else     every one
===========================================  ==========

Thinning a stream leaves holes in its sequence numbers, which a ground station reads as link
loss; so the frames that are kept are renumbered per sender (and their CRC recomputed) to the
gap-free sequence a ground station expects from a link that loses nothing. With a signing key
(``arc-bridge --signing-key``) every frame forwarded is signed by the bridge, after its
renumbering (the signature covers the number); without one, signed frames keep their numbers.

Inbound bytes go through ``bridge.wire.ingress.Inbound`` (from a ground station: heartbeats, the
parameter protocol, and the commands, FTP and stream requests ground stations send at
connection, ``GCS_COMMANDS``); what it accepts is handed to a callback, which the bridge uses
to publish the frames on ``arc/gcs/mavlink`` for the flight software.
"""

from __future__ import annotations

import select
import threading
import time
from collections.abc import Callable

from bridge.wire.ingress import Inbound, LinkCounts
from bridge.wire.mavlink import (
    HEADER_V2,
    IFLAG_SIGNED,
    frame_size,
    mavlink2,
    msgid_of,
    pack_frame,
    split_frames,
)
from bridge.wire.signing import timestamp_now

RATE_HZ = {
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: 25,
    mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 10,
    mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10,
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 1,
}
def resequence(frame: bytes, seq: int, key: bytes | None = None, link_id: int = 0,
               timestamp: int = 0) -> bytes:
    """A MAVLink 2 frame with sequence number ``seq`` and its CRC recomputed. With ``key`` the
    frame goes out signed with it (a signature it had is replaced: the number it covers has
    changed); without, a signed frame comes back unchanged, as do unknown message ids."""
    size = frame_size(frame)
    if size < 12 or len(frame) != size:
        return frame
    signed = frame[2] & IFLAG_SIGNED
    if signed and key is None:
        return frame
    msgid = msgid_of(frame)
    n = HEADER_V2 + frame[1]
    if msgid not in mavlink2.mavlink_map:
        return frame
    return pack_frame(msgid, frame[10:n], seq=seq, system_id=frame[5],
                      component_id=frame[6], signing_key=key, link_id=link_id,
                      timestamp=timestamp)


class Decimator:
    """Keeps at most one frame of each rate-limited message id per sender and period of
    simulated time, and renumbers what it keeps per sender."""

    def __init__(self, rates: dict[int, float] = RATE_HZ, signing_key: bytes | None = None):
        self.period_ns = {k: int(1e9 / v) for k, v in rates.items()}
        self.key = signing_key
        self._ts = 0
        self._slot: dict[tuple, int] = {}
        self._seq: dict[tuple[int, int], int] = {}
        self.kept = self.thinned = 0

    def select(self, payload: bytes, t_ns: int) -> bytes:
        keep = []
        for msgid, frame in split_frames(payload):
            v2 = msgid >= 0 and len(frame) >= 12
            sender = (frame[5], frame[6]) if v2 else (-1, -1)
            period = self.period_ns.get(msgid)
            if period is not None:
                slot, key = t_ns // period, (sender, msgid)
                if self._slot.get(key) == slot:
                    self.thinned += 1
                    continue
                self._slot[key] = slot
            if v2:
                seq = self._seq.get(sender, 0)
                self._seq[sender] = seq + 1
                if self.key is not None:  # strictly increasing, as signing requires
                    self._ts = max(self._ts + 1, timestamp_now())
                frame = resequence(frame, seq, self.key, 0, self._ts)
            keep.append(frame)
        self.kept += len(keep)
        return b"".join(keep)


class PeerLink:
    """One pymavlink connection, written by the bridge's main loop and read by a thread of its
    own. ``on_frames(accepted)`` is called from that thread with the ``(message, frame)`` pairs
    ``inbound`` accepted from one read."""

    def __init__(self, url: str, inbound: Inbound,
                 on_frames: Callable[[list[tuple[object, bytes]]], None]):
        from pymavlink import mavutil

        self.url = url
        self.conn = mavutil.mavlink_connection(url, source_system=255)
        self.inbound = inbound
        self.on_frames = on_frames
        self.bytes_in = self.bytes_out = 0
        self.last_heartbeat = None  # time.monotonic() of the peer's last HEARTBEAT
        self._stop = threading.Event()
        self._lock = threading.Lock()  # inbound's counters are read by the main loop
        self._thread = threading.Thread(target=self._run, daemon=True, name="gcs-reader")
        self._thread.start()

    def write(self, frames: bytes) -> None:
        if frames:
            self.conn.write(frames)
            self.bytes_out += len(frames)

    def _run(self) -> None:
        fd = getattr(self.conn, "fd", None)
        while not self._stop.is_set():
            if fd is not None:
                try:
                    ready, _, _ = select.select([fd], [], [], 0.1)
                except (OSError, ValueError):  # closed under us
                    return
                if not ready:
                    continue
            try:
                data = self.conn.recv()
            except OSError:
                if self._stop.wait(0.1):
                    return
                continue
            if not data:
                if fd is None:
                    self._stop.wait(0.01)
                continue
            if isinstance(data, str):
                data = data.encode("latin-1")
            self.bytes_in += len(data)
            with self._lock:
                accepted = self.inbound.feed(data)
            for msg, _ in accepted:
                if msg.get_type() == "HEARTBEAT":
                    self.last_heartbeat = time.monotonic()
            if accepted:
                self.on_frames(accepted)

    def counters(self) -> dict[str, int]:
        with self._lock:
            return dict(self.inbound.counters)

    def drop_counts(self) -> LinkCounts:
        """What the link received, dropped and lost so far, read under the reader thread's
        lock."""
        with self._lock:
            return self.inbound.link_counts()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()
