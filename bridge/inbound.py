"""Every MAVLink byte stream that comes into the stack from outside goes through ``Inbound``:
the ground station's commands on the bridge's UDP link, the flight computer's frames on the
hardware-in-the-loop serial line, and what the flight software reads from either.

It parses, keeps what this link accepts (by message type and by sender) and counts, then drops,
everything else, so one place decides what reaches the flight software and one set of counters
says what was thrown away. A frame that is kept comes back with its raw bytes, which the bridge
forwards unchanged.
"""

from __future__ import annotations

from collections.abc import Iterable

from .mavlink_codec import Decoder

# What each link lets through.
GCS_COMMANDS = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
                          "HEARTBEAT"})
HIL_FROM_FLIGHT_COMPUTER = frozenset({"HEARTBEAT", "ACTUATOR_OUTPUT_STATUS",
                                      "SERVO_OUTPUT_RAW", "STATUSTEXT", "ATTITUDE",
                                      "PARAM_VALUE", "NAMED_VALUE_INT", "SYS_STATUS"})
HIL_TO_FLIGHT_COMPUTER = frozenset({"HIL_SENSOR", "STATUSTEXT", "PARAM_REQUEST_LIST",
                                    "PARAM_REQUEST_READ", "PARAM_SET", "HEARTBEAT"})


class Inbound:
    """One inbound MAVLink stream: ``feed(bytes)`` returns the accepted ``(message, frame)``
    pairs. ``sources`` (``(system, component)`` pairs, component 0 meaning any) limits who may
    send; None accepts any sender.

    Counters (all in ``counters``): ``accepted``; ``dropped_bad_frames`` (bad CRC, garbage,
    truncated or unknown message ids, which the parser reports alike); ``dropped_wrong_source``;
    ``dropped_not_accepted_type``; ``dropped_seq_gaps`` (frames the sender's sequence numbers
    say were lost on the way) and ``duplicates``.
    """

    def __init__(self, accept: Iterable[str], sources: Iterable[tuple[int, int]] | None = None):
        self.accept = frozenset(accept)
        self.sources = None if sources is None else tuple(sources)
        self._decoder = Decoder()
        self._accepted = self._wrong_source = self._not_accepted = 0

    def _source_ok(self, sysid: int, compid: int) -> bool:
        if self.sources is None:
            return True
        return any(sysid == s and c in (0, compid) for s, c in self.sources)

    def feed(self, data: bytes) -> list[tuple[object, bytes]]:
        out = []
        for msg in self._decoder.feed(data):
            if msg.get_type() not in self.accept:
                self._not_accepted += 1
                continue
            if not self._source_ok(msg.get_srcSystem(), msg.get_srcComponent()):
                self._wrong_source += 1
                continue
            self._accepted += 1
            out.append((msg, bytes(msg.get_msgbuf())))
        return out

    @property
    def counters(self) -> dict[str, int]:
        st = self._decoder.stats
        return {"accepted": self._accepted, "dropped_bad_frames": st.bad_frames,
                "dropped_wrong_source": self._wrong_source,
                "dropped_not_accepted_type": self._not_accepted,
                "dropped_seq_gaps": st.seq_gaps, "duplicates": st.duplicates}

    @property
    def dropped(self) -> int:
        k = self.counters
        return (k["dropped_bad_frames"] + k["dropped_wrong_source"]
                + k["dropped_not_accepted_type"] + k["dropped_seq_gaps"])

    def drop_rate_centipercent(self) -> int:
        """SYS_STATUS.drop_rate_comm: dropped over all frames seen, in 0.01 %."""
        dropped = self.dropped
        total = self._accepted + dropped
        return round(10_000 * dropped / total) if total else 0
