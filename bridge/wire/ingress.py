"""Every MAVLink byte stream that comes into the stack from outside goes through here.

Inbound bytes from outside (a ground station over UDP, a flight computer on a serial line) go
through ``Ingress``: it finds frames itself and hands only whole, CRC-checked (and, with signing
configured, authenticated) frames of accepted types and sources to pymavlink for decoding.
pymavlink's own parser (``parse_buffer``, even with ``robust_parsing``) takes a frame's length
byte on trust: a corrupted length or a frame cut short makes it swallow the valid frames that
follow, and it returns frames of unknown message ids without checking their CRC. The scanner
here never consumes a valid frame as part of a bad one:

- bytes that cannot start a frame (not STX 0xFD, or 0xFD with incompatibility flags other
  than "signed") are garbage, counted in bytes and in runs. MAVLink 1 frames (STX 0xFE) are
  garbage too: every peer of these links speaks MAVLink 2, a MAVLink 1 frame cannot be
  signed, and its one-byte ids, mostly known, with no length rule pymavlink could check, make
  a stray 0xFE inside a bad frame pass for a frame start (and swallow what follows) about
  once in 10^5 bad frames;
- a candidate frame is taken whole when its CRC (with the message's CRC_EXTRA) is right and,
  if it is signed, no valid frame starts inside its signature block (which the CRC does not
  cover: a signed frame cut short there would otherwise take the next frame's first 13 bytes
  as its signature);
- otherwise the bytes it claims are searched for the start of a valid frame: if one starts
  inside, the candidate was cut short (``truncated``) and ends there; if none does, it is
  dropped whole as ``bad_crc`` (or ``unknown_msgid`` when its id is not in the dialect, whose
  CRC cannot be checked);
- a candidate still incomplete when the stream ends (``end()``, or every datagram with
  ``datagrams=True``) is ``truncated``.

A bad candidate's bytes may thus need up to one more maximum frame (280 bytes) before the
decision; the result does not depend on how the bytes were split into reads.

``Inbound`` is the thin layer each link uses on top: it fixes what the link accepts (by message
type and by sender) and names the counters, so one place decides what reaches the flight
software and one set of counters says what was thrown away. A frame that is kept comes back
with its raw bytes, which the bridge forwards unchanged.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from typing import NamedTuple

from bridge.wire.mavlink import (
    _CRC_EXTRA,
    HEADER_V2,
    IFLAG_SIGNED,
    SIG_LEN,
    STX_V2,
    _crc16,
    frame_size,
    mavlink2,
    msgid_of,
    type_ids,
)
from bridge.wire.signing import Signing, signature_fields, signature_ok

# --- the frame scanner -------------------------------------------------------------------------

_VALID, _BAD_CRC, _UNKNOWN, _INCOMPLETE, _NOT_A_FRAME = range(5)


def _candidate(buf: bytearray, i: int, end: int, whole: bool = True) -> tuple[int, int]:
    """(status, claimed length) of the frame that would start at ``buf[i]`` (an STX). With
    ``whole=False`` the CRC-covered part is enough to call it valid (its signature block may
    still be on its way)."""
    avail = end - i
    if avail < 3:
        return _INCOMPLETE, 0
    flags = buf[i + 2]
    if flags & ~IFLAG_SIGNED:
        return _NOT_A_FRAME, 0  # a flag we cannot handle: the spec says drop; no length
    plen = buf[i + 1]
    body = HEADER_V2 + plen
    n = body + 2 + (SIG_LEN if flags else 0)
    if avail < (n if whole else body + 2):
        return _INCOMPLETE, n
    extra = _CRC_EXTRA.get(msgid_of(buf, i))
    if extra is None:
        return _UNKNOWN, n
    crc = _crc16(bytes((extra,)), _crc16(bytes(buf[i + 1:i + body])))
    if crc != buf[i + body] | buf[i + body + 1] << 8:
        return _BAD_CRC, n
    return _VALID, n


@dataclass
class IngressStats:
    """Counters of one inbound link; every name is present, at 0, from the start.

    Every byte fed ends in exactly one of: an accepted frame, a dropped frame (one of
    ``FRAME_DROPS``), a garbage run, or the scanner's buffer (``Ingress.pending``). So
    ``bytes_in == frame_bytes + garbage_bytes + pending`` and
    ``frames == accepted + sum(FRAME_DROPS)`` always hold.
    """

    bytes_in: int = 0
    frames: int = 0  # delimited frames, accepted or dropped
    frame_bytes: int = 0
    accepted: int = 0
    garbage_bytes: int = 0  # bytes that are part of no frame
    garbage_runs: int = 0  # runs of such bytes between frames
    truncated: int = 0  # cut short by the start of a valid frame, or by the end of the stream
    bad_crc: int = 0
    unknown_msgid: int = 0  # a message id not in the dialect (its CRC cannot be checked)
    unsigned: int = 0  # signing configured, frame not signed (and not of unsigned_types)
    bad_signature: int = 0
    replayed: int = 0  # timestamp not newer than the stream's last, or out of the clock's window
    wrong_source: int = 0  # (system id, component id) not among the accepted sources
    not_accepted_type: int = 0  # a valid message of a type this link does not take
    undecodable: int = 0  # CRC right but pymavlink could not build the message
    seq_gaps: int = 0  # frames lost, from the per-source sequence numbers
    duplicates: int = 0  # the same sequence number twice in a row
    lost_by_source: dict[tuple[int, int], int] = field(default_factory=dict)

    def dropped(self) -> int:
        """Frames dropped plus garbage runs: SYS_STATUS's errors_comm before saturation."""
        return sum(getattr(self, k) for k in FRAME_DROPS) + self.garbage_runs

    def lost(self) -> int:
        """Frames that never arrived, by the senders' sequence numbers. A frame dropped before
        its number is read (garbage, cut, bad CRC, unknown id, signing) leaves a gap too, and
        is already counted as dropped: only the gaps beyond those are losses."""
        early = self.garbage_runs + sum(getattr(self, k) for k in EARLY_DROPS)
        return max(0, self.seq_gaps - early)

    def link_counts(self) -> LinkCounts:
        dropped = self.dropped()  # accepted + dropped == frames + garbage runs
        return LinkCounts(received=self.accepted + dropped, dropped=dropped, lost=self.lost())

    def bad_frames(self) -> int:
        """What was not a frame at all: garbage runs, cut frames, bad CRCs, unknown ids."""
        return (self.garbage_runs + self.truncated + self.bad_crc + self.unknown_msgid
                + self.undecodable)

    def as_dict(self) -> dict[str, int]:
        """The counters, flat, for a NodeReport or summary (``lost_by_source`` as
        ``lost_<sys>_<comp>``)."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "lost_by_source"}
        d.update({f"lost_{s}_{c}": n for (s, c), n in sorted(self.lost_by_source.items())})
        return d


FRAME_DROPS = ("truncated", "bad_crc", "unknown_msgid", "unsigned", "bad_signature", "replayed",
               "wrong_source", "not_accepted_type", "undecodable")
# dropped before the sequence number is watched (with garbage runs); wrong_source frames are
# not watched at all, not_accepted_type and undecodable ones after it
EARLY_DROPS = ("truncated", "bad_crc", "unknown_msgid", "unsigned", "bad_signature", "replayed")


class LinkCounts(NamedTuple):
    """What SYS_STATUS says of one inbound link."""

    received: int  # frames delimited (kept or dropped) and runs of garbage
    dropped: int  # of those, what was dropped: errors_comm
    lost: int  # frames sent that never arrived, from the senders' sequence numbers


def sys_status_comm(links: Iterable[LinkCounts]) -> tuple[int, int]:
    """(errors_comm, drop_rate_comm) of SYS_STATUS over ``links``. errors_comm is what was
    received and dropped (the MAVLink definition: packets corrupted on reception), saturated
    to uint16. drop_rate_comm is what did not get through, dropped or lost, as a share of what
    was sent (received + lost), in 0.01 % (10000 = nothing got through). Neither counts a
    valid frame that was kept, whatever becomes of it next."""
    received = dropped = lost = 0
    for n in links:
        received += n.received
        dropped += n.dropped
        lost += n.lost
    sent = received + lost
    rate = 0 if sent == 0 else round(10_000 * (dropped + lost) / sent)
    return min(dropped, 0xFFFF), rate


class Ingress:
    """The filter for one inbound MAVLink byte stream (a UDP socket or a serial line).

    - ``accept``: message type names this link takes (``None``: every type of the dialect).
    - ``sources``: accepted (system id, component id) pairs, component ``None`` meaning any
      component of that system (``None``: any source).
    - ``signing``: a ``Signing`` config, or ``None`` (signatures are then not checked).
    - ``datagrams``: each ``feed()`` is a whole unit (a UDP datagram): a frame it leaves
      incomplete is counted truncated, nothing carries over. Otherwise bytes may arrive split
      anywhere (a serial line) and ``end()`` closes the stream.
    - ``track_seq``: watch the per-source sequence numbers of authenticated frames.

    Checks run in this order and a dropped frame is counted once, by the first it fails:
    framing (garbage, truncated, bad CRC, unknown id), signing (unsigned, bad signature,
    replayed), source, type. With signing, a stream's timestamp and the local signing clock
    advance only when a frame is accepted.
    """

    def __init__(self, accept: Iterable[str] | None = None,
                 sources: Iterable[tuple[int, int | None]] | None = None,
                 signing: Signing | None = None, datagrams: bool = False,
                 track_seq: bool = True):
        self.accept_ids = None if accept is None else type_ids(accept)
        self.any_component: frozenset[int] | None = None
        self.exact_sources: frozenset[tuple[int, int]] | None = None
        if sources is not None:
            sources = list(sources)
            self.any_component = frozenset(s for s, c in sources if c is None)
            self.exact_sources = frozenset((s, c) for s, c in sources if c is not None)
        self.signing = signing
        self._unsigned_ids = type_ids(signing.unsigned_types) if signing else frozenset()
        self.datagrams = datagrams
        self.track_seq = track_seq
        self.stats = IngressStats()
        self.stream_timestamps: dict[tuple[int, int, int], int] = {}  # (sys, comp, link)
        self.signing_timestamp = 0  # newest timestamp accepted
        self._mav = mavlink2.MAVLink(None)  # decodes only; no key, no callbacks
        self._buf = bytearray()
        self._in_garbage = False
        self._last_seq: dict[tuple[int, int], int] = {}

    @property
    def pending(self) -> int:
        """Bytes held back, waiting for the rest of a frame."""
        return len(self._buf)

    def feed(self, data: bytes) -> list:
        """Bytes in, the accepted messages out, in order."""
        self.stats.bytes_in += len(data)
        self._buf += data
        return self._scan(final=self.datagrams)

    def end(self) -> list:
        """The stream has ended: what is still buffered is decided (a frame left incomplete
        is truncated)."""
        return self._scan(final=True)

    def sys_status_comm(self) -> tuple[int, int]:
        """(errors_comm, drop_rate_comm) of this link for SYS_STATUS (``sys_status_comm``)."""
        return sys_status_comm([self.stats.link_counts()])

    # -- scanning --

    def _scan(self, final: bool) -> list:
        buf = self._buf
        end = len(buf)
        pos = 0
        out: list = []
        while pos < end:
            if buf[pos] != STX_V2:
                k = _next_stx(buf, pos + 1, end)
                self._garbage(k - pos)
                pos = k
                continue
            status, n = _candidate(buf, pos, end)
            if status == _VALID:
                frame = bytes(buf[pos:pos + n])
                sig_ok = False
                if frame[2] & IFLAG_SIGNED:
                    # The CRC does not cover the signature block: a frame cut short inside it
                    # would take the first bytes of the next frame as its signature. A right
                    # signature proves it whole; otherwise look there for a frame's start, and
                    # with a key anywhere in it: a wrong signature also catches a corrupted
                    # frame that passed the 16-bit CRC by chance.
                    sig_ok = self.signing is not None and signature_ok(self.signing.key, frame)
                    if not sig_ok:
                        lo = pos + 1 if self.signing is not None else pos + n - SIG_LEN
                        j = self._hunt(lo, pos + n, end, final)
                        if j == -1:
                            break
                        if j is not None:
                            self._drop("truncated", j - pos)
                            pos = j
                            continue
                self._frame(frame, sig_ok, out)
                pos += n
                continue
            if status == _NOT_A_FRAME:
                self._garbage(1)
                pos += 1
                continue
            if status == _INCOMPLETE:
                if not final:
                    break
                j = self._hunt(pos + 1, end, end, final)
                stop = end if j is None else j
                self._drop("truncated", stop - pos)
                pos = stop
                continue
            j = self._hunt(pos + 1, pos + n, end, final)
            if j == -1:  # a frame that may start inside is not complete yet
                break
            if j is not None:
                self._drop("truncated", j - pos)
                pos = j
            else:
                self._drop("bad_crc" if status == _BAD_CRC else "unknown_msgid", n)
                pos += n
        del buf[:pos]
        return out

    def _hunt(self, lo: int, hi: int, end: int, final: bool) -> int | None:
        """Where in ``buf[lo:hi]`` the first valid frame starts; None if none does, -1 if
        that cannot be decided before more bytes arrive."""
        buf = self._buf
        j = lo
        while j < hi:
            j = _next_stx(buf, j, hi)
            if j >= hi:
                return None
            status, _ = _candidate(buf, j, end, whole=False)
            if status == _VALID:
                return j
            if status == _INCOMPLETE and not final:
                return -1
            j += 1
        return None

    def _garbage(self, n: int) -> None:
        st = self.stats
        st.garbage_bytes += n
        if not self._in_garbage:
            st.garbage_runs += 1
            self._in_garbage = True

    def _drop(self, counter: str, n: int) -> None:
        st = self.stats
        st.frames += 1
        st.frame_bytes += n
        setattr(st, counter, getattr(st, counter) + 1)
        self._in_garbage = False

    # -- one CRC-checked frame --

    def _frame(self, frame: bytes, sig_ok: bool, out: list) -> None:
        st = self.stats
        n = len(frame)
        signed = frame[2] & IFLAG_SIGNED
        seq, sysid, compid = frame[4], frame[5], frame[6]
        msgid = msgid_of(frame)
        sg = self.signing
        stream = None
        if sg is not None:
            if not signed:
                if msgid not in self._unsigned_ids:
                    return self._drop("unsigned", n)
            else:
                if not sig_ok:
                    return self._drop("bad_signature", n)
                link_id, ts = signature_fields(frame)
                stream = (sysid, compid, link_id)
                last = self.stream_timestamps.get(stream)
                local = max(sg.clock(), self.signing_timestamp)
                if (last is not None and ts <= last) or ts + sg.max_behind < local or (
                        sg.max_ahead is not None and ts > local + sg.max_ahead):
                    return self._drop("replayed", n)
        if self.exact_sources is not None and sysid not in self.any_component and (
                (sysid, compid) not in self.exact_sources):
            return self._drop("wrong_source", n)
        if self.track_seq:
            self._watch_seq((sysid, compid), seq)
        if self.accept_ids is not None and msgid not in self.accept_ids:
            return self._drop("not_accepted_type", n)
        try:
            msg = self._mav.decode(bytearray(frame))
        except mavlink2.MAVError:
            return self._drop("undecodable", n)
        if stream is not None:  # only now: a frame not accepted must not move the clocks
            self.stream_timestamps[stream] = ts
            if ts > self.signing_timestamp:
                self.signing_timestamp = ts
            msg._signed = True
            msg._link_id = link_id
        st.frames += 1
        st.frame_bytes += n
        st.accepted += 1
        self._in_garbage = False
        out.append(msg)

    def _watch_seq(self, key: tuple[int, int], seq: int) -> None:
        last = self._last_seq.get(key)
        if last is not None:
            gap = (seq - last - 1) & 0xFF
            if gap == 0xFF:
                self.stats.duplicates += 1
            elif gap:
                self.stats.seq_gaps += gap
                lost = self.stats.lost_by_source
                lost[key] = lost.get(key, 0) + gap
        self._last_seq[key] = seq


def _next_stx(buf: bytearray, lo: int, hi: int) -> int:
    """Index of the first STX (0xFD) in ``buf[lo:hi]``, or ``hi``."""
    a = buf.find(STX_V2, lo, hi)
    return a if a >= 0 else hi


# --- the recorder's and the plant's decoder ----------------------------------------------------


@dataclass
class LinkStats:
    frames: int = 0
    bad_frames: int = 0  # garbage runs, truncated, bad CRC, unknown ids: counted and dropped
    seq_gaps: int = 0  # frames lost, from the MAVLink sequence numbers
    duplicates: int = 0


class Decoder:
    """Parses a byte stream of MAVLink 2 frames of any type and source, counting and dropping
    what is bad and watching the per-sender sequence number for lost or repeated frames: an
    ``Ingress`` that accepts everything the dialect knows, with the counters folded into
    ``LinkStats``."""

    def __init__(self, track_seq: bool = True) -> None:
        self.ingress = Ingress(track_seq=track_seq)

    @property
    def stats(self) -> LinkStats:
        s = self.ingress.stats
        return LinkStats(frames=s.accepted, bad_frames=s.bad_frames(), seq_gaps=s.seq_gaps,
                         duplicates=s.duplicates)

    def feed(self, data: bytes) -> list:
        return self.ingress.feed(data)

    def count_read(self, frame: bytes) -> None:
        """A frame read without this decoder, whole, unsigned and CRC-checked by the caller
        (``bridge.wire.mavlink.command_fields_of``): counted and sequence-watched as if it had
        been fed, so the link's figures stay whole. Only between whole payloads: nothing of
        an earlier one may be left buffered."""
        ing = self.ingress
        st = ing.stats
        n = len(frame)
        st.bytes_in += n
        st.frames += 1
        st.frame_bytes += n
        st.accepted += 1
        if ing.track_seq:
            ing._watch_seq((frame[5], frame[6]), frame[4])

    def feed_first(self, data: bytes) -> list:
        """Parse only the first frame of a payload: the hot path of the plant, which needs
        the fin command (always the first frame) and leaves link statistics of the rest to
        the bridge, which parses every frame. The payload is a whole unit: a first frame cut
        short is counted, not kept for the next payload."""
        n = frame_size(data)
        if n:
            data = data[:n]
        ing = self.ingress
        ing.stats.bytes_in += len(data)
        ing._buf += data
        return ing._scan(final=True)


# What each link lets through. From a ground station: the parameter protocol, and what ground
# stations send every autopilot at connection (commands, MAVLink FTP, stream requests), which
# the flight software answers (``flightsw.gcs_services``); anything else is dropped and counted.
GCS_COMMANDS = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
                          "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "FILE_TRANSFER_PROTOCOL",
                          "REQUEST_DATA_STREAM"})
HIL_FROM_FLIGHT_COMPUTER = frozenset({"HEARTBEAT", "ACTUATOR_OUTPUT_STATUS",
                                      "SERVO_OUTPUT_RAW", "STATUSTEXT", "ATTITUDE",
                                      "PARAM_VALUE", "NAMED_VALUE_INT", "SYS_STATUS",
                                      "COMMAND_ACK", "AUTOPILOT_VERSION",
                                      "FILE_TRANSFER_PROTOCOL"})
HIL_TO_FLIGHT_COMPUTER = frozenset({"HIL_SENSOR", "DEBUG_FLOAT_ARRAY", "STATUSTEXT"}
                                   | GCS_COMMANDS)


class Inbound:
    """One inbound MAVLink stream, filtered by ``Ingress``:
    ``feed(bytes)`` returns the accepted ``(message, frame)`` pairs. ``sources``
    (``(system, component)`` pairs, component 0 meaning any) limits who may send; None accepts
    any sender. ``signing_key`` (32 bytes) makes the link accept only frames signed with it;
    ``datagrams`` says each ``feed`` is one whole UDP datagram.

    ``counters``: ``accepted``, ``garbage_bytes``, ``duplicates``, and one ``dropped_<cause>``
    per cause Ingress tells apart (``truncated``, ``bad_crc``, ``unknown_msgid``, ``unsigned``,
    ``bad_signature``, ``replayed``, ``wrong_source``, ``not_accepted_type``,
    ``undecodable``, ``garbage_runs``; ``seq_gaps``: frames the sender's sequence numbers say
    were lost on the way).
    """

    def __init__(self, accept: Iterable[str], sources: Iterable[tuple[int, int]] | None = None,
                 signing_key: bytes | None = None, datagrams: bool = False):
        srcs = None if sources is None else [(s, c or None) for s, c in sources]
        self.ingress = Ingress(accept=accept, sources=srcs,
                               signing=Signing(signing_key) if signing_key else None,
                               datagrams=datagrams)

    def feed(self, data: bytes) -> list[tuple[object, bytes]]:
        return [(m, bytes(m.get_msgbuf())) for m in self.ingress.feed(data)]

    @property
    def counters(self) -> dict[str, int]:
        st = self.ingress.stats
        out = {"accepted": st.accepted, "garbage_bytes": st.garbage_bytes,
               "duplicates": st.duplicates, "dropped_garbage_runs": st.garbage_runs,
               "dropped_seq_gaps": st.seq_gaps}
        out.update({f"dropped_{k}": getattr(st, k) for k in FRAME_DROPS})
        return out

    @property
    def bad_frames(self) -> int:
        """Frames that were not frames: garbage runs, cut, bad CRC, unknown ids."""
        return self.ingress.stats.bad_frames()

    @property
    def dropped(self) -> int:
        """Frames dropped and garbage runs (SYS_STATUS errors_comm before saturation)."""
        return self.ingress.stats.dropped()

    def link_counts(self) -> LinkCounts:
        return self.ingress.stats.link_counts()

    def drop_rate_centipercent(self) -> int:
        """SYS_STATUS.drop_rate_comm of this link alone, in 0.01 % (``sys_status_comm``)."""
        return self.ingress.sys_status_comm()[1]
