"""Every MAVLink byte stream that comes into the stack from outside goes through ``Inbound``:
the ground station's commands on the bridge's UDP link, the flight computer's frames on the
hardware-in-the-loop serial line, and what the flight software reads from either.

It is a thin layer over ``bridge.mavlink_codec.Ingress`` (the frame scanner and signing check):
it fixes what each link accepts (by message type and by sender), counts, then drops,
everything else, so one place decides what reaches the flight software and one set of counters
says what was thrown away. A frame that is kept comes back with its raw bytes, which the bridge
forwards unchanged.
"""

from __future__ import annotations

from collections.abc import Iterable

from .mavlink_codec import FRAME_DROPS, Ingress
from .mavlink_signing import Signing

# What each link lets through.
GCS_COMMANDS = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
                          "HEARTBEAT"})
HIL_FROM_FLIGHT_COMPUTER = frozenset({"HEARTBEAT", "ACTUATOR_OUTPUT_STATUS",
                                      "SERVO_OUTPUT_RAW", "STATUSTEXT", "ATTITUDE",
                                      "PARAM_VALUE", "NAMED_VALUE_INT", "SYS_STATUS"})
HIL_TO_FLIGHT_COMPUTER = frozenset({"HIL_SENSOR", "STATUSTEXT", "PARAM_REQUEST_LIST",
                                    "PARAM_REQUEST_READ", "PARAM_SET", "HEARTBEAT"})


class Inbound:
    """One inbound MAVLink stream, filtered by ``bridge.mavlink_codec.Ingress``:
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

    def drop_rate_centipercent(self) -> int:
        """SYS_STATUS.drop_rate_comm: dropped over all frames seen, in 0.01 %."""
        return self.ingress.sys_status_comm()[1]
