"""The hardware-in-the-loop line's protocol, shared by both of its ends: the bridge
(``bridge.hil``) and the flight computer (``flightsw.serial_link``).

Down the line go the plant's sensor samples as the vehicle carries them (``VehicleSpec.
hil_encode``: the rocket's as ``HIL_SENSOR``, body axes FRD, SI units, pressures in hPa; any
other vehicle's by default as ``DEBUG_FLOAT_ARRAY``), ``time_usec`` = the sample's simulated
time; up come the flight computer's frames (its commands as ``ACTUATOR_OUTPUT_STATUS`` with
``time_usec`` = the sample answered). ``END_TEXT`` ends a flight; the flight computer answers
with its counters as NAMED_VALUE_INT and ``PEER_DONE``. Units and axes follow ``bridge.wire.units``.
"""

from __future__ import annotations

from bridge.wire.mavlink import mavlink2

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


def line_load(imu_rate_hz: float, control_rate_hz: float, baud: int,
              sample_bytes: int = HIL_SENSOR_BYTES, command_bytes: int = COMMAND_BYTES,
              ) -> tuple[float, float]:
    """Fraction of each direction of an 8N1 line at ``baud`` the flight's traffic takes:
    (down: samples of ``sample_bytes``, up: commands of ``command_bytes``; the defaults are the
    rocket's HIL_SENSOR and its two fins' commands)."""
    bytes_s = baud / 10.0
    return (imu_rate_hz * sample_bytes / bytes_s, control_rate_hz * command_bytes / bytes_s)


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
