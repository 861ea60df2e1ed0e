"""The hardware-in-the-loop line's protocol, shared by both of its ends: the bridge
(``bridge.hil``) and the flight computer (``flightsw.serial_link``).

Down the line go the plant's sensor samples as MAVLink ``HIL_SENSOR`` (body axes FRD, SI units,
pressures in hPa, ``time_usec`` = the sample's simulated time); up come the flight computer's
frames (its fin commands as ``ACTUATOR_OUTPUT_STATUS`` with ``time_usec`` = the sample
answered). ``END_TEXT`` ends a flight; the flight computer answers with its counters as
NAMED_VALUE_INT and ``PEER_DONE``. Units and axes follow ``bridge.wire.units``.
"""

from __future__ import annotations

import math

from bridge.wire import contract as c
from bridge.wire.atmosphere import isa
from bridge.wire.mavlink import mavlink2
from bridge.wire.units import from_body, to_body

DEFAULT_BAUD = 230400
END_TEXT = "arc-sitl: flight over"  # STATUSTEXT that ends a HIL flight
PEER_DONE = "done"  # the flight computer's last NAMED_VALUE_INT
PEER_LOSSES = ("lost", "seq_gaps", "bad_frames", "dup", "ooo")  # its counts of what it lost
BRIDGE_COMPONENT = mavlink2.MAV_COMP_ID_UDP_BRIDGE
HIL_SENSOR_BYTES = 74  # one frame on the wire, as pymavlink packs it (MAVLink 2, unsigned)
COMMAND_BYTES = 52  # ACTUATOR_OUTPUT_STATUS (2 fins) and SERVO_OUTPUT_RAW


class HilError(ValueError):
    """A device specification or serial port that cannot be used."""


def parse_device(spec: str) -> tuple[str, int]:
    """``DEVICE[:BAUD]`` -> (device, baud); the baud defaults to ``DEFAULT_BAUD``."""
    dev, sep, baud = spec.rpartition(":")
    if sep and baud.isdigit() and dev:
        return dev, int(baud)
    if sep and dev and not baud.isdigit() and "/" not in baud:
        raise HilError(f"{spec!r}: the baud rate after ':' must be a whole number")
    return spec, DEFAULT_BAUD


def line_load(imu_rate_hz: float, control_rate_hz: float, baud: int) -> tuple[float, float]:
    """Fraction of each direction of an 8N1 line at ``baud`` the flight's traffic takes:
    (down: HIL_SENSOR, up: fin commands)."""
    bytes_s = baud / 10.0
    return (imu_rate_hz * HIL_SENSOR_BYTES / bytes_s,
            control_rate_hz * COMMAND_BYTES / bytes_s)


def imu_to_hil(sample: c.ImuSample, sensors) -> tuple:
    """(accel [m/s^2], gyro [rad/s], both body FRD; pressure [hPa]; pressure altitude [m];
    temperature [degC]; pitot differential pressure [hPa]) of an IMU sample in its sensors'
    own axes and units (``sensors``: the scenario's ``[sensors]``)."""
    gyro = to_body(sample.gyro, sensors.gyro.unit, sensors.gyro.axes)
    accel = to_body(sample.accel, sensors.accel.unit, sensors.accel.axes)
    alt = sample.baro_alt_m
    if math.isfinite(alt):
        t_k, p_pa, _, _ = isa(min(max(alt, -4000.0), 80_000.0))
    else:
        t_k, p_pa = math.nan, math.nan
    return accel, gyro, p_pa / 100.0, alt, t_k - 273.15, sample.diff_pressure_pa / 100.0


def hil_to_imu(msg, sensors, seq: int, t_ns: int | None = None) -> c.ImuSample:
    """The inverse of ``imu_to_hil``: a HIL_SENSOR message back in the sensors' own axes and
    units, so the flight software's one conversion (``flightsw.core.roll_rate_of``) applies
    unchanged. Float32 on the wire: the values come back to about 7 digits. ``t_ns`` is the
    sample's time when the caller knows it better than ``time_usec`` says it (an IMU period
    that is not whole microseconds)."""
    gyro = from_body((msg.xgyro, msg.ygyro, msg.zgyro), sensors.gyro.unit, sensors.gyro.axes)
    accel = from_body((msg.xacc, msg.yacc, msg.zacc), sensors.accel.unit, sensors.accel.axes)
    t_ns = msg.time_usec * 1000 if t_ns is None else t_ns
    return c.ImuSample(seq=seq, t_ns=t_ns, gyro=gyro, accel=accel,
                       baro_alt_m=msg.pressure_alt, diff_pressure_pa=msg.diff_pressure * 100.0)


def open_serial(device: str, baud: int, write_timeout_s: float):
    """The serial port of either end, non-blocking for reads, with whatever an earlier session
    left in its input discarded (a flight never acts on another flight's bytes); a port that
    cannot be opened is a ``HilError`` naming it."""
    import serial

    try:
        port = serial.Serial(device, baudrate=baud, timeout=0, write_timeout=write_timeout_s)
        port.reset_input_buffer()
    except (serial.SerialException, ValueError, OSError) as exc:
        raise HilError(f"cannot open serial device {device} at {baud} baud: {exc}") from None
    return port
