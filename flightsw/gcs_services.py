"""What a ground station asks of an autopilot at connection besides its parameters, answered
as the MAVLink services define the answers, so that it never waits for a reply that will not
come.

- **Commands** (COMMAND_LONG, COMMAND_INT): every command addressed to us (our system and
  component, or broadcast) gets a COMMAND_ACK addressed to its sender. The flight software
  carries out two: MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION and
  MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, both ACCEPTED and followed by AUTOPILOT_VERSION. A
  REQUEST_MESSAGE for a message we do not send is DENIED (the command is known, its argument
  is not served); every other command is UNSUPPORTED. A ground station that hears nothing
  retries a command several times before it gives up; one that hears UNSUPPORTED stops at
  once.
- **AUTOPILOT_VERSION** says what is served and nothing more (``CAPABILITIES``): MAVLink 2,
  parameters as floats (every value is REAL32), COMMAND_INT. Not FTP.
- **MAVLink FTP** (FILE_TRANSFER_PROTOCOL): the flight software has no file system, so every
  request is answered with a NAK of error ``UnknownCommand`` in the protocol's layout (the
  request's session and opcode, its sequence number plus one). This is what makes a ground
  station that tries FTP first for the parameters (MAVProxy asks for ``@PARAM/param.pck``)
  fall back to the parameter protocol at once instead of after its ten retries. Serving
  ``@PARAM/param.pck`` instead would mean sessions and burst reads in the control loop's
  process for an ArduPilot extension, when every ground station also speaks the standard
  protocol that ``params.ParamServer`` answers, and sets go through PARAM_SET either way. A
  NAK is stateless, so a retried request gets the same answer, as the protocol requires.
  Replies (ACK, NAK) sent to us are not answered: two servers would answer each other forever.
- **REQUEST_DATA_STREAM** (deprecated, and without a reply in the protocol): taken and counted;
  the telemetry's rates are fixed by the bridge.

Nothing here reads or changes the loop's configuration or state, so replay needs none of it.
The answers go out with the step's other frames; ``params.CommandQueue`` gives these frames
the same per-step budget as the parameter protocol's.
"""

from __future__ import annotations

import struct
from importlib import metadata

from bridge.wire.mavlink import COMPONENT_ID, SYSTEM_ID, Encoder, mavlink2

SERVICE_TYPES = frozenset({"COMMAND_LONG", "COMMAND_INT", "FILE_TRANSFER_PROTOCOL",
                           "REQUEST_DATA_STREAM"})
CAPABILITIES = (mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)

# seq_number, session, opcode, size, req_opcode, burst_complete, padding, offset
FTP_HEADER = struct.Struct("<HBBBBBBI")
FTP_PAYLOAD_LEN = 251
_FTP_REPLIES = (mavlink2.MAV_FTP_OPCODE_ACK, mavlink2.MAV_FTP_OPCODE_NAK)


def software_version(version: str | None = None) -> int:
    """AUTOPILOT_VERSION.flight_sw_version of the package's ``major.minor.patch``: a byte each,
    then the release type, ``FIRMWARE_VERSION_TYPE_DEV`` (0 when the package is not
    installed)."""
    if version is None:
        try:
            version = metadata.version("arc-sitl")
        except metadata.PackageNotFoundError:
            return 0
    parts = [int(p) if p.isdigit() else 0 for p in (version.split(".") + ["0", "0"])[:3]]
    major, minor, patch = (min(p, 255) for p in parts)
    return major << 24 | minor << 16 | patch << 8 | mavlink2.FIRMWARE_VERSION_TYPE_DEV


def ftp_nak(request: list[int] | bytes, error: int) -> list[int]:
    """The FTP payload of a NAK answering the request ``request`` (a FILE_TRANSFER_PROTOCOL
    payload): its sequence number plus one, its session, opcode NAK, one byte of data (the
    error), and ``req_opcode`` the request's opcode."""
    seq, session, opcode = FTP_HEADER.unpack_from(bytes(request[:FTP_HEADER.size]))[:3]
    head = FTP_HEADER.pack((seq + 1) & 0xFFFF, session, mavlink2.MAV_FTP_OPCODE_NAK, 1, opcode,
                           0, 0, 0)
    out = list(head) + [error]
    return out + [0] * (FTP_PAYLOAD_LEN - len(out))


class Services:
    """Answers commands, FTP and stream requests (``SERVICE_TYPES``) for one component.

    ``handle(msg)`` returns the frames to send back (b"" when there is nothing to say)."""

    def __init__(self, encoder: Encoder, system_id: int = SYSTEM_ID,
                 component_id: int = COMPONENT_ID, capabilities: int = CAPABILITIES):
        self.encoder = encoder
        self.ids = (system_id, component_id)
        self.capabilities = capabilities
        self.version = software_version()
        self.counters = {"commands": 0, "commands_accepted": 0, "commands_denied": 0,
                         "commands_unsupported": 0, "autopilot_versions_sent": 0,
                         "ftp_naks": 0, "ftp_replies_ignored": 0, "stream_requests_ignored": 0,
                         "services_not_for_us": 0}

    def _for_us(self, msg) -> bool:
        ok = (msg.target_system in (0, self.ids[0])
              and msg.target_component in (0, self.ids[1]))
        if not ok:
            self.counters["services_not_for_us"] += 1
        return ok

    def handle(self, msg) -> bytes:
        kind = msg.get_type()
        if kind not in SERVICE_TYPES or not self._for_us(msg):
            return b""
        if kind == "FILE_TRANSFER_PROTOCOL":
            return self._ftp(msg)
        if kind == "REQUEST_DATA_STREAM":
            self.counters["stream_requests_ignored"] += 1
            return b""
        return self._command(msg)

    def _ftp(self, msg) -> bytes:
        if msg.payload[3] in _FTP_REPLIES:
            self.counters["ftp_replies_ignored"] += 1
            return b""
        self.counters["ftp_naks"] += 1
        return self.encoder.encode(self.encoder.mav.file_transfer_protocol_encode(
            0, msg.get_srcSystem(), msg.get_srcComponent(),
            ftp_nak(msg.payload, mavlink2.MAV_FTP_ERR_UNKNOWNCOMMAND)))

    def _command(self, msg) -> bytes:
        k = self.counters
        k["commands"] += 1
        cmd = msg.command
        if cmd == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            served = msg.param1 == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION  # NaN: not
            result = mavlink2.MAV_RESULT_ACCEPTED if served else mavlink2.MAV_RESULT_DENIED
        elif cmd == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            served = msg.param1 == 1
            result = mavlink2.MAV_RESULT_ACCEPTED if served else mavlink2.MAV_RESULT_DENIED
        else:
            served, result = False, mavlink2.MAV_RESULT_UNSUPPORTED
        k[{mavlink2.MAV_RESULT_ACCEPTED: "commands_accepted",
           mavlink2.MAV_RESULT_DENIED: "commands_denied"}.get(result,
                                                             "commands_unsupported")] += 1
        enc = self.encoder
        out = enc.encode(enc.mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(),
                                                    msg.get_srcComponent()))
        if served:  # after the ACK, as the command protocol has it
            out += self.autopilot_version()
        return out

    def autopilot_version(self) -> bytes:
        self.counters["autopilot_versions_sent"] += 1
        enc = self.encoder
        return enc.encode(enc.mav.autopilot_version_encode(
            self.capabilities, self.version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0))
