"""The hardware-in-the-loop line's protocol, shared by both of its ends: the bridge
(``bridge.hil``) and the flight computer (``flightsw.serial_link``).

Down the line go the plant's sensor samples as the vehicle carries them (``VehicleSpec.
hil_encode``: the rocket's as ``HIL_SENSOR``, body axes FRD, SI units, pressures in hPa; any
other vehicle's by default as ``DEBUG_FLOAT_ARRAY``), ``time_usec`` = the sample's simulated
time; up come the flight computer's frames (its commands as ``ACTUATOR_OUTPUT_STATUS`` with
``time_usec`` = the sample answered). ``END_TEXT`` ends a flight; the flight computer answers
with its counters as NAMED_VALUE_INT and ``PEER_DONE``. Units and axes follow ``bridge.wire.units``.

The line is a serial device (``DEVICE[:BAUD]``) or a socket named as pymavlink names them
(``parse_link``): ``udpin:HOST:PORT`` (``udp:`` too) and ``tcpin:HOST:PORT`` listen, and the
flight software speaks first; ``udpout:HOST:PORT`` and ``tcp:HOST:PORT`` go to a flight software
that listens. The page for a firmware engineer is ``docs/hil-protocol.md``.
"""

from __future__ import annotations

from typing import NamedTuple

from bridge.wire.mavlink import mavlink2

DEFAULT_BAUD = 230400
END_TEXT = "arc-sitl: flight over"  # STATUSTEXT that ends a HIL flight
PEER_DONE = "done"  # the flight computer's last NAMED_VALUE_INT
PEER_LOSSES = ("lost", "seq_gaps", "bad_frames", "dup", "ooo")  # its counts of what it lost
BRIDGE_COMPONENT = mavlink2.MAV_COMP_ID_UDP_BRIDGE
HIL_SENSOR_BYTES = 74  # one frame on the wire, as pymavlink packs it (MAVLink 2, unsigned)
COMMAND_BYTES = 52  # ACTUATOR_OUTPUT_STATUS (2 fins) and SERVO_OUTPUT_RAW


SOCKET_KINDS = ("udpin", "udpout", "tcpin", "tcp")  # udp: is udpin, as pymavlink takes it
LISTENING = ("udpin", "tcpin")  # the kinds whose peer speaks (or connects) first
PEER_KIND = {"udpin": "udpout", "udpout": "udpin", "tcpin": "tcp", "tcp": "tcpin"}
HEARTBEAT_PERIOD_S = 1.0  # the bridge's HEARTBEAT down a line, by the wall clock
LINE_OPEN_TEXT = "HIL line open on"  # arc-bridge's line, with the URL it listens on


class HilError(ValueError):
    """A device specification or serial port that cannot be used."""


class LinkSpec(NamedTuple):
    """One end of a HIL line: ``kind`` "serial" (``device``, ``baud``) or one of
    ``SOCKET_KINDS`` (``host``, ``port``; port 0 on a listening kind: any free one)."""

    kind: str
    device: str = ""
    baud: int = 0
    host: str = ""
    port: int = 0

    @property
    def is_socket(self) -> bool:
        return self.kind != "serial"

    @property
    def url(self) -> str:
        if not self.is_socket:
            return f"{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.kind}:{host}:{self.port}"

    def peer(self) -> LinkSpec:
        """The other end of a socket line, as the flight software opens it: a listening
        bridge's ``udpin:0.0.0.0:P`` is ``udpout:127.0.0.1:P`` there."""
        if not self.is_socket:
            raise HilError(f"{self.url}: the other end of a serial line is the cable's")
        host = {"0.0.0.0": "127.0.0.1", "::": "::1", "": "127.0.0.1"}.get(self.host, self.host)
        return self._replace(kind=PEER_KIND[self.kind], host=host)


def parse_link(spec: str) -> LinkSpec:
    """``udpin:HOST:PORT``, ``udp:HOST:PORT``, ``udpout:HOST:PORT``, ``tcpin:HOST:PORT``,
    ``tcp:HOST:PORT`` (pymavlink's connection strings; HOST may be ``[v6 address]``), else a
    serial ``DEVICE[:BAUD]``. A malformed socket string is a ``HilError`` naming it."""
    kind, sep, rest = spec.partition(":")
    kind = "udpin" if kind == "udp" else kind
    if not sep or kind not in SOCKET_KINDS:
        device, baud = parse_device(spec)
        return LinkSpec("serial", device=device, baud=baud)
    host, sep, port = rest.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise HilError(f"{spec!r}: expected {kind}:HOST:PORT, the port a number from 0 to "
                       "65535")
    if int(port) == 0 and kind not in LISTENING:
        raise HilError(f"{spec!r}: {kind} goes to a flight software that listens: it needs "
                       "that port, not 0")
    return LinkSpec(kind, host=host, port=int(port))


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
