"""MAVLink 2 on the wire, with pymavlink (common dialect).

The flight software's commands are the pair PX4 and ArduPilot use for outputs, for any
vehicle:

- ``ACTUATOR_OUTPUT_STATUS``: ``time_usec`` = simulated time of the sample the command
  answers (this is how lockstep matches an answer to its sample), ``active`` = bitmask of the
  actuators, ``actuator[i]`` = actuator i's command in its unit (a fin's deflection [rad], a
  torque [N m]), float32; up to 32.
- ``SERVO_OUTPUT_RAW``: the first 8 as servo pulse widths for ground stations, 1500 us at
  neutral and 1500 +- 500 us at the actuator's limit.

plus ``HEARTBEAT`` at 1 Hz with the vehicle's ``MAV_TYPE`` (the rocket's ``MAV_TYPE_ROCKET``).

Inbound bytes from outside never meet pymavlink's parser: they go through
``bridge.wire.ingress``, which finds, checks and filters frames itself.

Framing is read in one place, ``frame_size``: the scanner, the plant's first-frame decode, the
ground-station thinning and the flight software's command queue all size a frame by it, and
all of them know MAVLink 2 only (STX 0xFD).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable

import fastcrc

from bridge.wire.signing import timestamp_now

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

SYSTEM_ID = 1
COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
N_ACTUATORS = 32  # ACTUATOR_OUTPUT_STATUS.actuator length
PWM_NEUTRAL_US = 1500
PWM_SPAN_US = 500

STX_V2 = mavlink2.PROTOCOL_MARKER_V2  # 0xFD
IFLAG_SIGNED = mavlink2.MAVLINK_IFLAG_SIGNED
HEADER_V2 = 10  # with STX
SIG_LEN = mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN  # 13
MAX_FRAME = HEADER_V2 + 255 + 2 + SIG_LEN  # 280

_CRC_EXTRA: dict[int, int] = {mid: cls.crc_extra for mid, cls in mavlink2.mavlink_map.items()}
_TYPE_IDS: dict[str, int] = {cls.msgname: mid for mid, cls in mavlink2.mavlink_map.items()}
_TYPE_NAMES: dict[int, str] = {mid: name for name, mid in _TYPE_IDS.items()}
_crc16 = fastcrc.crc16.mcrf4xx


# --- the two command frames, packed here ------------------------------------------------------
# Every control step of every path sends them, and pymavlink's generic pack() costs about as
# much as the rest of the flight software's step. They are packed here with struct and the
# native CRC instead, byte for byte what pymavlink makes (tests/test_mavlink_codec.py holds
# them to it on random values); a signing link goes through pymavlink.
_AOS_ID = mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
_SOR_ID = mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
_AOS = struct.Struct("<QI32f")
_SOR = struct.Struct("<IHHHHHHHHBHHHHHHHH")
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_AOS_EXTRA = bytes([mavlink2.mavlink_map[_AOS_ID].crc_extra])
_SOR_EXTRA = bytes([mavlink2.mavlink_map[_SOR_ID].crc_extra])


def _frame(seq: int, sysid: int, compid: int, msgid: int, payload: bytes, extra: bytes) -> bytes:
    """An unsigned MAVLink 2 frame: the payload's trailing zeros cut (at least one byte kept,
    as the protocol says), header, payload, CRC-16/MCRF4XX over all but the STX and the
    message's CRC extra byte."""
    n = len(payload.rstrip(b"\0")) or 1
    body = _HEADER.pack(STX_V2, n, 0, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16)
    body += payload[:n]
    return body + _CRC.pack(_crc16(memoryview(body)[1:].tobytes() + extra))


def _payload_of(frame: bytes, msgid: int, extra: bytes) -> bytes | None:
    """The payload (trailing zeros cut, as sent) of one whole, unsigned frame of ``msgid``
    whose CRC checks; None for anything else."""
    if len(frame) < HEADER_V2 + 2 or frame[0] != STX_V2 or frame[2] & IFLAG_SIGNED:
        return None
    n = frame[1]
    if len(frame) != HEADER_V2 + n + 2 or (frame[7] | frame[8] << 8 | frame[9] << 16) != msgid:
        return None
    if _crc16(frame[1:HEADER_V2 + n] + extra) != _CRC.unpack_from(frame, HEADER_V2 + n)[0]:
        return None
    return frame[HEADER_V2:HEADER_V2 + n]


def fin_frame_of(frame: bytes) -> tuple[int, tuple[float, ...]] | None:
    """(time_usec, commands) of one whole, unsigned ACTUATOR_OUTPUT_STATUS frame whose CRC
    checks; None for anything else (which the caller hands to the full decoder, to be counted
    or dropped there). The plant's hot path: the first frame of every answer is this one."""
    payload = _payload_of(frame, _AOS_ID, _AOS_EXTRA)
    if payload is None:
        return None
    values = _AOS.unpack(payload.ljust(_AOS.size, b"\0"))
    return values[0], values[2:2 + bin(values[1]).count("1")]


_SOR_FIELDS = ("time_usec", *(f"servo{i}_raw" for i in range(1, 9)), "port",
               *(f"servo{i}_raw" for i in range(9, 17)))
_SOR_ORDER = ("time_usec", "port", *(f"servo{i}_raw" for i in range(1, 17)))


def command_fields_of(frame: bytes) -> tuple[str, dict] | None:
    """(message name, fields as pymavlink's ``to_dict`` gives them) of one whole, unsigned
    ACTUATOR_OUTPUT_STATUS or SERVO_OUTPUT_RAW frame whose CRC checks; None for anything
    else. The decoded copies of a long flight's commands, without pymavlink's generic unpack
    (tests/test_mavlink_codec.py holds the two equal)."""
    if len(frame) < HEADER_V2:
        return None
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    if msgid == _AOS_ID:
        payload = _payload_of(frame, _AOS_ID, _AOS_EXTRA)
        if payload is None:
            return None
        v = _AOS.unpack(payload.ljust(_AOS.size, b"\0"))
        return "ACTUATOR_OUTPUT_STATUS", {"mavpackettype": "ACTUATOR_OUTPUT_STATUS",
                                          "time_usec": v[0], "active": v[1],
                                          "actuator": list(v[2:])}
    if msgid == _SOR_ID:
        payload = _payload_of(frame, _SOR_ID, _SOR_EXTRA)
        if payload is None:
            return None
        by_name = dict(zip(_SOR_FIELDS, _SOR.unpack(payload.ljust(_SOR.size, b"\0")),
                           strict=True))
        return "SERVO_OUTPUT_RAW", {"mavpackettype": "SERVO_OUTPUT_RAW",
                                    **{k: by_name[k] for k in _SOR_ORDER}}
    return None


def pwm_us(value: float, limit: float) -> int:
    """A command as a servo pulse width: 1500 us at 0, 1500 +- 500 us at +-limit."""
    x = max(-1.0, min(1.0, value / limit)) if value == value else 0.0
    return int(round(PWM_NEUTRAL_US + PWM_SPAN_US * x))


class Encoder:
    """Encodes the flight software's messages; keeps the MAVLink sequence counter.

    With ``signing_key`` every frame is signed on ``link_id`` with a timestamp from ``clock``
    (10 us units since 2015-01-01), strictly increasing from frame to frame even if the clock
    stands still or steps back."""

    def __init__(self, system_id: int = SYSTEM_ID, component_id: int = COMPONENT_ID,
                 signing_key: bytes | None = None, link_id: int = 0, clock=timestamp_now):
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._pad = [0.0] * N_ACTUATORS
        self._clock = clock
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("signing key must be 32 bytes")
            sg = self.mav.signing
            sg.secret_key = bytes(signing_key)
            sg.link_id = link_id
            sg.sign_outgoing = True
            sg.timestamp = clock()

    def actuator_command(self, time_usec: int, values: list[float] | tuple[float, ...],
                         limits: list[float] | tuple[float, ...]) -> bytes:
        """ACTUATOR_OUTPUT_STATUS (``values``, float32, in the actuators' units) and
        SERVO_OUTPUT_RAW (the first 8 as pulse widths, full scale at ``limits``)."""
        n = len(values)
        actuators = list(values) + self._pad[n:]
        mav = self.mav
        servos = [pwm_us(v, lim) for v, lim in zip(values, limits, strict=True)][:8]
        servos += [0] * (8 - len(servos))
        if mav.signing.sign_outgoing:
            a = self._pack(mav.actuator_output_status_encode(time_usec, (1 << n) - 1,
                                                             actuators))
            b = self._pack(mav.servo_output_raw_encode(time_usec & 0xFFFFFFFF, 0, *servos))
            return a + b
        seq = mav.seq
        sysid, compid = mav.srcSystem, mav.srcComponent
        a = _frame(seq, sysid, compid, _AOS_ID,
                   _AOS.pack(time_usec, (1 << n) - 1, *actuators), _AOS_EXTRA)
        b = _frame((seq + 1) % 256, sysid, compid, _SOR_ID,
                   _SOR.pack(time_usec & 0xFFFFFFFF, *servos, 0, *(0,) * 8), _SOR_EXTRA)
        mav.seq = (seq + 2) % 256
        return a + b

    def fin_command(self, time_usec: int, fins_rad: list[float], max_rad: float) -> bytes:
        """The rocket's fin commands: ``actuator_command`` with every fin's limit ``max_rad``."""
        return self.actuator_command(time_usec, fins_rad, [max_rad] * len(fins_rad))

    def _pack(self, msg) -> bytes:
        # pack() stamps the current sequence number; MAVLink.send() would advance it, but we
        # hand the bytes to Zenoh ourselves, so advance it here.
        mav = self.mav
        sg = mav.signing
        if sg.sign_outgoing:  # pack() signs with this timestamp and then adds one
            sg.timestamp = max(sg.timestamp, self._clock())
        frame = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return frame

    def encode(self, msg) -> bytes:
        """Any pymavlink message (``enc.mav.param_set_encode(...)``) as one frame."""
        return self._pack(msg)

    def statustext(self, text: str, severity: int = mavlink2.MAV_SEVERITY_CRITICAL) -> bytes:
        """STATUSTEXT, the text cut to the field's 50 characters."""
        return self._pack(self.mav.statustext_encode(severity, text.encode()[:50]))

    def heartbeat(self, armed: bool = True, mav_type: int = mavlink2.MAV_TYPE_ROCKET) -> bytes:
        """The flight software's HEARTBEAT, as the vehicle type it flies."""
        mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        return self._pack(self.mav.heartbeat_encode(
            mav_type,
            mavlink2.MAV_AUTOPILOT_GENERIC,
            mode | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            0,
            mavlink2.MAV_STATE_ACTIVE,
        ))

    def param_value(self, name: str, value: float, count: int, index: int) -> bytes:
        """PARAM_VALUE of one REAL32 parameter; ``name`` at most 16 characters."""
        return self._pack(self.mav.param_value_encode(
            name.encode()[:16], value, mavlink2.MAV_PARAM_TYPE_REAL32, count, index))

    def attitude(self, time_boot_ms: int, roll: float, rollspeed: float,
                 pitch: float = 0.0, yaw: float = 0.0, pitchspeed: float = 0.0,
                 yawspeed: float = 0.0) -> bytes:
        """ATTITUDE [rad, rad/s]; ``time_boot_ms`` wraps at 2^32."""
        return self._pack(self.mav.attitude_encode(time_boot_ms & 0xFFFFFFFF, roll, pitch, yaw,
                                                   rollspeed, pitchspeed, yawspeed))

    def sys_status(self, errors_comm: int, drop_rate_comm: int, sensors: int = 0,
                   load: int = 0) -> bytes:
        """SYS_STATUS with the link's drop counts (``errors_comm``, saturating at 65535;
        ``drop_rate_comm`` in centi-percent) and no battery (unknown)."""
        return self._pack(self.mav.sys_status_encode(
            sensors, sensors, sensors, load, 0xFFFF, -1, -1,
            max(0, min(10_000, drop_rate_comm)), max(0, min(0xFFFF, errors_comm)), 0, 0, 0, 0))

    def heartbeat_as(self, mav_type: int, autopilot: int = mavlink2.MAV_AUTOPILOT_INVALID,
                     state: int = mavlink2.MAV_STATE_ACTIVE) -> bytes:
        """HEARTBEAT of a component that is not the autopilot (the bridge, a simulator)."""
        return self._pack(self.mav.heartbeat_encode(mav_type, autopilot, 0, 0, state))

    def hil_sensor(self, time_usec: int, accel: tuple[float, float, float],
                   gyro: tuple[float, float, float], abs_pressure_hpa: float,
                   pressure_alt_m: float, temperature_c: float,
                   diff_pressure_hpa: float = 0.0) -> bytes:
        """HIL_SENSOR: body-frame specific force [m/s^2] and rate [rad/s], static and
        differential pressure [hPa], pressure altitude [m]; no magnetometer."""
        updated = 0b111 | 0b111000 | (1 << 9) | (1 << 10) | (1 << 11) | (1 << 12)
        return self._pack(self.mav.hil_sensor_encode(
            time_usec, *accel, *gyro, 0.0, 0.0, 0.0, abs_pressure_hpa, diff_pressure_hpa,
            pressure_alt_m, temperature_c, updated, 0))

    def debug_float_array(self, time_usec: int, name: str, data: list[float]) -> bytes:
        """DEBUG_FLOAT_ARRAY: up to 58 float32 values, ``name`` at most 10 characters."""
        return self._pack(self.mav.debug_float_array_encode(
            time_usec, name.encode()[:10], 0, list(data) + [0.0] * (58 - len(data))))

    def named_value_int(self, time_boot_ms: int, name: str, value: int) -> bytes:
        """NAMED_VALUE_INT, ``name`` at most 10 characters."""
        return self._pack(self.mav.named_value_int_encode(
            time_boot_ms & 0xFFFFFFFF, name.encode()[:10], max(-2**31, min(2**31 - 1, value))))


def pack_frame(msgid: int, payload: bytes, *, seq: int = 0, system_id: int = SYSTEM_ID,
               component_id: int = COMPONENT_ID, crc_extra: int | None = None,
               signing_key: bytes | None = None, link_id: int = 0, timestamp: int = 0) -> bytes:
    """One MAVLink 2 frame from raw parts, without pymavlink: for test peers and fuzzing,
    including frames pymavlink would refuse to make (unknown ids: give ``crc_extra``)."""
    from bridge.wire.signing import sign

    if crc_extra is None:
        crc_extra = _CRC_EXTRA[msgid]
    flags = IFLAG_SIGNED if signing_key is not None else 0
    hdr = struct.pack("<BBBBBBBHB", STX_V2, len(payload), flags, 0, seq & 0xFF, system_id,
                      component_id, msgid & 0xFFFF, msgid >> 16)
    body = hdr + bytes(payload)
    frame = body + struct.pack("<H", _crc16(bytes((crc_extra,)), _crc16(body[1:])))
    if signing_key is not None:
        frame = sign(signing_key, frame, link_id, timestamp)
    return frame


def frame_size(data, i: int = 0) -> int:
    """Length of the MAVLink 2 frame whose STX is at ``data[i]``, from its header: header,
    payload, CRC and, when signed, the signature block. 0 when ``data[i]`` is not an STX of
    MAVLink 2 or the header's first three bytes are not all there yet."""
    if len(data) < i + 3 or data[i] != STX_V2:
        return 0
    return HEADER_V2 + data[i + 1] + 2 + (SIG_LEN if data[i + 2] & IFLAG_SIGNED else 0)


def msgid_of(frame, i: int = 0) -> int:
    """The 24-bit message id in a MAVLink 2 header at ``frame[i]`` (10 header bytes there)."""
    return frame[i + 7] | frame[i + 8] << 8 | frame[i + 9] << 16


def split_frames(data: bytes) -> list[tuple[int, bytes]]:
    """(message id, frame) of each MAVLink 2 frame in a payload, from the headers alone (no CRC
    check, no decoding: for payloads of the stack's own, which ``Ingress`` already checked or
    which the flight software made). From the first byte that does not start a frame, the rest
    is returned as one piece with id -1."""
    out = []
    i, n = 0, len(data)
    while i < n:
        size = frame_size(data, i) if i + HEADER_V2 <= n else 0
        if not size:
            out.append((-1, data[i:]))
            break
        out.append((msgid_of(data, i), data[i:i + size]))
        i += size
    return out


def type_ids(names: Iterable[str]) -> frozenset[int]:
    """Message ids of type names; an unknown name is an error that names it."""
    out = set()
    for name in names:
        mid = _TYPE_IDS.get(name)
        if mid is None:
            raise ValueError(f"unknown MAVLink message type {name!r} (common dialect)")
        out.add(mid)
    return frozenset(out)


def type_name(msgid: int) -> str | None:
    """The dialect's name of a message id, None if it has none."""
    return _TYPE_NAMES.get(msgid)


def fin_command_of(msg) -> tuple[int, list[float]] | None:
    """(time_usec, commands) of an ACTUATOR_OUTPUT_STATUS message, None for any other
    message."""
    if msg.get_type() != "ACTUATOR_OUTPUT_STATUS":
        return None
    n = bin(msg.active).count("1")
    return msg.time_usec, list(msg.actuator[:n])
