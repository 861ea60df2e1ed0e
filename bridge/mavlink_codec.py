"""MAVLink 2 on the wire, with pymavlink (common dialect).

The flight software's fin command is the pair PX4 and ArduPilot use for outputs:

- ``ACTUATOR_OUTPUT_STATUS``: ``time_usec`` = simulated time of the IMU sample the command
  answers (this is how lockstep matches an answer to its sample), ``active`` = bitmask of the
  fins, ``actuator[i]`` = fin i deflection command [rad], float32.
- ``SERVO_OUTPUT_RAW``: the same command as servo pulse widths for ground stations,
  1500 us at neutral and 1500 +- 500 us at the deflection limit.

plus ``HEARTBEAT`` at 1 Hz with ``MAV_TYPE_ROCKET``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

SYSTEM_ID = 1
COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
N_ACTUATORS = 32  # ACTUATOR_OUTPUT_STATUS.actuator length
PWM_NEUTRAL_US = 1500
PWM_SPAN_US = 500


def pwm_us(fin_rad: float, max_rad: float) -> int:
    x = max(-1.0, min(1.0, fin_rad / max_rad))
    return int(round(PWM_NEUTRAL_US + PWM_SPAN_US * x))


class Encoder:
    """Encodes the flight software's messages; keeps the MAVLink sequence counter."""

    def __init__(self, system_id: int = SYSTEM_ID, component_id: int = COMPONENT_ID):
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._pad = [0.0] * N_ACTUATORS

    def fin_command(self, time_usec: int, fins_rad: list[float], max_rad: float) -> bytes:
        n = len(fins_rad)
        actuators = list(fins_rad) + self._pad[n:]
        mav = self.mav
        a = self._pack(mav.actuator_output_status_encode(time_usec, (1 << n) - 1, actuators))
        servos = [pwm_us(f, max_rad) for f in fins_rad] + [0] * (8 - n)
        b = self._pack(mav.servo_output_raw_encode(time_usec & 0xFFFFFFFF, 0, *servos[:8]))
        return a + b

    def _pack(self, msg) -> bytes:
        # pack() stamps the current sequence number; MAVLink.send() would advance it, but we
        # hand the bytes to Zenoh ourselves, so advance it here.
        mav = self.mav
        frame = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return frame

    def statustext(self, text: str, severity: int = mavlink2.MAV_SEVERITY_CRITICAL) -> bytes:
        """STATUSTEXT, the text cut to the field's 50 characters."""
        return self._pack(self.mav.statustext_encode(severity, text.encode()[:50]))

    def heartbeat(self, armed: bool = True) -> bytes:
        mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        return self._pack(self.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_ROCKET,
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
                   pressure_alt_m: float, temperature_c: float) -> bytes:
        """HIL_SENSOR: body-frame specific force [m/s^2] and rate [rad/s], static pressure
        [hPa], pressure altitude [m]; no magnetometer or differential pressure."""
        updated = 0b111 | 0b111000 | (1 << 9) | (1 << 11) | (1 << 12)
        return self._pack(self.mav.hil_sensor_encode(
            time_usec, *accel, *gyro, 0.0, 0.0, 0.0, abs_pressure_hpa, 0.0, pressure_alt_m,
            temperature_c, updated, 0))

    def named_value_int(self, time_boot_ms: int, name: str, value: int) -> bytes:
        """NAMED_VALUE_INT, ``name`` at most 10 characters."""
        return self._pack(self.mav.named_value_int_encode(
            time_boot_ms & 0xFFFFFFFF, name.encode()[:10], max(-2**31, min(2**31 - 1, value))))


@dataclass
class LinkStats:
    frames: int = 0
    bad_frames: int = 0  # bad CRC, garbage, truncated: counted and dropped
    seq_gaps: int = 0  # frames lost, from the MAVLink sequence numbers
    duplicates: int = 0


class Decoder:
    """Parses a byte stream of MAVLink 2 frames, counting and dropping what is bad and
    watching the per-sender sequence number for lost or repeated frames."""

    def __init__(self, track_seq: bool = True) -> None:
        self.track_seq = track_seq
        self.mav = mavlink2.MAVLink(None)
        self.mav.robust_parsing = True
        self.stats = LinkStats()
        self._last_seq: dict[tuple[int, int], int] = {}

    def feed(self, data: bytes) -> list:
        out = []
        for msg in self.mav.parse_buffer(data) or ():
            if msg.get_type() == "BAD_DATA":
                self.stats.bad_frames += 1
                continue
            self.stats.frames += 1
            if not self.track_seq:
                out.append(msg)
                continue
            hdr = msg.get_header()
            key = (hdr.srcSystem, hdr.srcComponent)
            last = self._last_seq.get(key)
            if last is not None:
                gap = (hdr.seq - last - 1) & 0xFF
                if gap == 0xFF:
                    self.stats.duplicates += 1
                elif gap:
                    self.stats.seq_gaps += gap
            self._last_seq[key] = hdr.seq
            out.append(msg)
        return out


    def feed_first(self, data: bytes) -> list:
        """Parse only the first frame of a payload: the hot path of the plant, which needs
        the fin command (always the first frame) and leaves link statistics of the rest to
        the bridge, which parses every frame."""
        if len(data) >= 3 and data[0] == mavlink2.PROTOCOL_MARKER_V2:
            n = mavlink2.HEADER_LEN_V2 + data[1] + 2  # header (with STX), payload, CRC
            if data[2] & mavlink2.MAVLINK_IFLAG_SIGNED:
                n += mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN
            data = data[:n]
        return self.feed(data)


def fin_command_of(msg) -> tuple[int, list[float]] | None:
    """(time_usec, fins) of an ACTUATOR_OUTPUT_STATUS message, None for any other message."""
    if msg.get_type() != "ACTUATOR_OUTPUT_STATUS":
        return None
    n = bin(msg.active).count("1")
    return msg.time_usec, list(msg.actuator[:n])
