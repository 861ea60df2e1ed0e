"""Screening of what a process takes from Zenoh, before it is used or recorded.

On a flight without ``--secure`` any peer that reaches a port can publish on any key. What the
stack's own nodes send always has the contract's form: a JSON message of the key's type
(``bridge.wire.contract``) or whole MAVLink 2 frames, with the 16-byte ``stamp`` attachment.
Anything else is rejected: counted per key (``Rejections``, ``rejected[KEY]`` in the node's
report) and dropped, never applied nor recorded. A message of the right form but wrong content
(a forged sample with plausible numbers) passes; keeping such peers out is ``--secure``'s job.

The checks are the cheap ones each receiver can afford on its hot path: the stamp's length,
msgspec's validation of a JSON message, the frame chain and CRCs of a MAVLink payload.
"""

from __future__ import annotations

import math
import struct

from bridge.wire import contract as c
from bridge.wire.mavlink import _CRC_EXTRA, HEADER_V2, _crc16, frame_size, mavlink2, msgid_of

MAX_KEYS = 32  # keys named one by one in a report; beyond, a peer cycling through
OTHER_KEYS = "other keys"  # invented keys could grow the report without bound
PREFIX = "rejected["


def stamp_of(attachment) -> tuple[int, int] | None:
    """(t_ns, seq) of a Zenoh sample's attachment, None when it is not a stamp."""
    return c.unstamp(attachment.to_bytes() if attachment is not None else None)


def frame_ok(data, i: int = 0) -> int:
    """The length of the MAVLink 2 frame at ``data[i]`` if it is whole and its CRC (of a
    message id the dialect knows) is right; 0 otherwise."""
    n = frame_size(data, i)
    if n == 0 or len(data) < i + n:
        return 0
    body = i + HEADER_V2 + data[i + 1]
    extra = _CRC_EXTRA.get(msgid_of(data, i))
    if extra is None:
        return 0
    crc = _crc16(bytes((extra,)), _crc16(bytes(data[i + 1:body])))
    return n if crc == data[body] | data[body + 1] << 8 else 0


_COMMAND = mavlink2.MAVLink_actuator_output_status_message
_COMMAND_ID = _COMMAND.id
_COMMAND_LEN = _COMMAND.unpacker.size  # MAVLink 2 cuts the payload's trailing zeros
_ACTUATORS = struct.Struct("<32f")  # after time_usec (8 bytes) and active (4)


def _command_finite(data, i: int) -> bool:
    """Whether the ACTUATOR_OUTPUT_STATUS frame at ``data[i]`` commands only numbers."""
    payload = bytes(data[i + HEADER_V2:i + HEADER_V2 + data[i + 1]]).ljust(_COMMAND_LEN, b"\0")
    return all(map(math.isfinite, _ACTUATORS.unpack_from(payload, 12)))


def whole_frames(data: bytes) -> bool:
    """Whether a payload is one or more whole, CRC-checked MAVLink 2 frames and nothing else,
    and a fin command in it (ACTUATOR_OUTPUT_STATUS) commands numbers, not NaN or infinity."""
    i, end = 0, len(data)
    while i < end:
        n = frame_ok(data, i)
        if not n or (msgid_of(data, i) == _COMMAND_ID and not _command_finite(data, i)):
            return False
        i += n
    return end > 0


class Rejections:
    """Messages rejected, by key: ``counters()`` gives them as ``rejected[KEY]`` for a
    NodeReport. A key may be counted from a Zenoh callback thread and the main thread at once
    only if they are different keys."""

    def __init__(self) -> None:
        self.by_key: dict[str, int] = {}

    def __call__(self, key: str) -> None:
        n = self.by_key
        if key not in n and len(n) >= MAX_KEYS:
            key = OTHER_KEYS
        n[key] = n.get(key, 0) + 1

    @property
    def total(self) -> int:
        return sum(self.by_key.values())

    def counters(self) -> dict[str, int]:
        return {f"{PREFIX}{k}]": v for k, v in sorted(self.by_key.items())}


def rejected_of(counters: dict[str, int]) -> dict[str, int]:
    """KEY -> count, from a report's ``rejected[KEY]`` counters."""
    return {k[len(PREFIX):-1]: v for k, v in counters.items()
            if k.startswith(PREFIX) and k.endswith("]")}
