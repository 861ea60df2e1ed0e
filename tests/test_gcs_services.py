"""What a ground station asks an autopilot at connection besides parameters
(flightsw/gcs_services.py): MAVLink FTP answered with a NAK, commands with COMMAND_ACK,
AUTOPILOT_VERSION on request with the capabilities actually served, all held to the control
loop's per-step budget, and none of it counted as a drop on the link. Real pymavlink frames
(FTP requests packed by pymavlink's own FTP client code); no sockets."""

from __future__ import annotations

import struct

import pytest
from pymavlink.mavftp_op import FTP_OP, OP_Ack, OP_ListDirectory, OP_Nack, OP_OpenFileRO

from bridge.wire.ingress import (
    GCS_COMMANDS,
    HIL_FROM_FLIGHT_COMPUTER,
    HIL_TO_FLIGHT_COMPUTER,
    Decoder,
    Inbound,
    LinkCounts,
    sys_status_comm,
)
from bridge.wire.mavlink import Encoder, mavlink2
from bridge.wire.scenario import load
from flightsw.core import make_config
from flightsw.gcs_services import SERVICE_TYPES, Services, software_version
from flightsw.laws.roll import LoopState
from flightsw.params import GCS_FRAMES_PER_STEP, CommandQueue, ParamServer

MAVPROXY = (255, 230)  # MAVProxy's system and component ids


def _gcs() -> Encoder:
    return Encoder(*MAVPROXY)


def _one(frame: bytes):
    (msg,) = Decoder().feed(frame)
    return msg


def _answers(services: Services, frame: bytes) -> list:
    return Decoder().feed(services.handle(_one(frame)))


def _ftp(gcs: Encoder, op: FTP_OP, target=(1, 1)) -> bytes:
    payload = op.pack()
    payload += bytearray(251 - len(payload))
    return gcs.encode(gcs.mav.file_transfer_protocol_encode(0, *target, payload))


def _header(msg) -> tuple:
    """(seq, session, opcode, size, req_opcode, burst_complete, pad, offset) of an FTP reply."""
    return struct.unpack("<HBBBBBBI", bytes(msg.payload[:12]))


# --- MAVLink FTP ----------------------------------------------------------------------------------

PARAM_PCK = b"@PARAM/param.pck?withdefaults=1"  # what MAVProxy asks for first


def test_the_parameter_file_request_is_refused_with_a_nak_the_client_can_match():
    gcs, srv = _gcs(), Services(Encoder())
    open_ro = FTP_OP(seq=7, session=42, opcode=OP_OpenFileRO, size=len(PARAM_PCK), req_opcode=0,
                     burst_complete=0, offset=0, payload=bytearray(PARAM_PCK))
    (nak,) = _answers(srv, _ftp(gcs, open_ro))
    assert nak.get_type() == "FILE_TRANSFER_PROTOCOL"
    assert (nak.get_srcSystem(), nak.get_srcComponent()) == (1, 1)
    assert (nak.target_system, nak.target_component, nak.target_network) == (*MAVPROXY, 0)
    seq, session, opcode, size, req_opcode, burst, _pad, offset = _header(nak)
    assert (seq, session, opcode, req_opcode) == (8, 42, OP_Nack, OP_OpenFileRO)
    assert (size, burst, offset) == (1, 0, 0)
    assert nak.payload[12] == mavlink2.MAV_FTP_ERR_UNKNOWNCOMMAND
    # not ERR_Fail, which MAVProxy takes for "already open" on a retried open, nor
    # NoSessionsAvailable, which it waits on forever
    assert nak.payload[12] not in (mavlink2.MAV_FTP_ERR_FAIL,
                                   mavlink2.MAV_FTP_ERR_NOSESSIONSAVAILABLE)
    # a retried request (same sequence number) gets the same answer, as the protocol requires
    (again,) = _answers(srv, _ftp(gcs, open_ro))
    assert list(again.payload) == list(nak.payload)
    assert srv.counters["ftp_naks"] == 2


def test_every_ftp_opcode_is_refused_and_the_sequence_number_wraps():
    gcs, srv = _gcs(), Services(Encoder())
    for opcode in range(0, 17):
        op = FTP_OP(seq=0xFFFF, session=3, opcode=opcode, size=0, req_opcode=0,
                    burst_complete=0, offset=0)
        (nak,) = _answers(srv, _ftp(gcs, op, target=(0, 0)))  # broadcast: answered too
        assert _header(nak)[:5] == (0, 3, OP_Nack, 1, opcode)


def test_ftp_replies_and_requests_for_others_are_not_answered():
    gcs, srv = _gcs(), Services(Encoder())
    for opcode in (OP_Ack, OP_Nack):  # another server's reply: answering it could loop
        op = FTP_OP(seq=1, session=1, opcode=opcode, size=0, req_opcode=OP_ListDirectory,
                    burst_complete=0, offset=0)
        assert srv.handle(_one(_ftp(gcs, op))) == b""
    op = FTP_OP(seq=1, session=1, opcode=OP_ListDirectory, size=1, req_opcode=0,
                burst_complete=0, offset=0, payload=bytearray(b"/"))
    for target in ((2, 1), (1, 240)):
        assert srv.handle(_one(_ftp(gcs, op, target))) == b""
    assert srv.counters["ftp_replies_ignored"] == 2
    assert srv.counters["services_not_for_us"] == 2 and srv.counters["ftp_naks"] == 0


# --- commands and AUTOPILOT_VERSION ---------------------------------------------------------------

def _command_long(gcs: Encoder, command: int, param1: float = 0.0, target=(1, 1)) -> bytes:
    return gcs.encode(gcs.mav.command_long_encode(*target, command, 0, param1, 0, 0, 0, 0, 0, 0))


def _command_int(gcs: Encoder, command: int, param1: float = 0.0) -> bytes:
    return gcs.encode(gcs.mav.command_int_encode(1, 1, 0, command, 0, 0, param1, 0, 0, 0, 0, 0,
                                                 0))


def _check_version(msg) -> None:
    assert msg.get_type() == "AUTOPILOT_VERSION"
    caps = msg.capabilities
    assert caps & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert caps & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    assert not caps & mavlink2.MAV_PROTOCOL_CAPABILITY_FTP  # only NAKs are served
    assert not caps & (mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                       | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                       | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)


@pytest.mark.parametrize("request_frame", [
    lambda g: _command_long(g, mavlink2.MAV_CMD_REQUEST_MESSAGE,
                            mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
    lambda g: _command_long(g, mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1),
    lambda g: _command_int(g, mavlink2.MAV_CMD_REQUEST_MESSAGE,
                           mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
], ids=["request_message", "request_autopilot_capabilities", "command_int"])
def test_autopilot_version_is_acked_and_sent_on_request(request_frame):
    gcs, srv = _gcs(), Services(Encoder())
    frame = request_frame(gcs)
    ack, version = _answers(srv, frame)  # the ACK first, then the message
    assert ack.get_type() == "COMMAND_ACK"
    assert ack.command == _one(frame).command and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == MAVPROXY
    _check_version(version)
    assert version.flight_sw_version == software_version()
    assert srv.counters["autopilot_versions_sent"] == 1


def test_the_software_version_is_packed_as_autopilots_pack_it():
    assert software_version("0.1.0") == 0x00010000 | mavlink2.FIRMWARE_VERSION_TYPE_DEV
    assert software_version("1.2.3rc1") == 0x01020000 | mavlink2.FIRMWARE_VERSION_TYPE_DEV
    assert software_version() == software_version("0.1.0")  # the installed package's


@pytest.mark.parametrize("command,param1,result", [
    (mavlink2.MAV_CMD_GET_HOME_POSITION, 0, mavlink2.MAV_RESULT_UNSUPPORTED),  # MAVProxy, 0.5 Hz
    (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, mavlink2.MAV_RESULT_UNSUPPORTED),
    (mavlink2.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1, mavlink2.MAV_RESULT_UNSUPPORTED),
    (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
     mavlink2.MAV_RESULT_DENIED),  # the command is served, that message is not
    (mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 2, mavlink2.MAV_RESULT_DENIED),
])
def test_other_commands_are_refused_with_an_ack_not_silence(command, param1, result):
    gcs, srv = _gcs(), Services(Encoder())
    for target in ((1, 1), (1, 0), (0, 0)):  # to us, to every component, to every system
        (ack,) = _answers(srv, _command_long(gcs, command, param1, target))
        assert (ack.command, ack.result) == (command, result)
        assert (ack.target_system, ack.target_component) == MAVPROXY
    assert srv.counters["commands"] == 3 and srv.counters["autopilot_versions_sent"] == 0


@pytest.mark.parametrize("param1", [float("nan"), float("inf"), -1e30, 148.5])
def test_a_request_with_a_nonsense_argument_is_denied(param1):
    gcs, srv = _gcs(), Services(Encoder())
    for command in (mavlink2.MAV_CMD_REQUEST_MESSAGE,
                    mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
        (ack,) = _answers(srv, _command_long(gcs, command, param1))
        assert ack.result == mavlink2.MAV_RESULT_DENIED


def test_commands_for_another_system_or_component_are_left_to_it():
    gcs, srv = _gcs(), Services(Encoder())
    for target in ((2, 1), (1, 240)):
        assert srv.handle(_one(_command_long(gcs, 400, 1, target))) == b""
    assert srv.counters["services_not_for_us"] == 2 and srv.counters["commands"] == 0


def test_a_data_stream_request_is_taken_and_needs_no_answer():
    gcs, srv = _gcs(), Services(Encoder())
    frame = gcs.encode(gcs.mav.request_data_stream_encode(1, 1, 0, 4, 1))
    assert srv.handle(_one(frame)) == b""
    assert srv.counters["stream_requests_ignored"] == 1


# --- through the accept lists and the per-step budget ---------------------------------------------

def test_every_service_type_is_accepted_on_the_ground_station_and_hil_links():
    assert SERVICE_TYPES <= GCS_COMMANDS and SERVICE_TYPES <= HIL_TO_FLIGHT_COMPUTER
    # and the flight computer's answers come back up the HIL line
    assert {"COMMAND_ACK", "AUTOPILOT_VERSION", "FILE_TRANSFER_PROTOCOL"} <= (
        HIL_FROM_FLIGHT_COMPUTER)


def test_a_flood_of_commands_and_ftp_is_held_to_the_per_step_budget():
    sc = load("ksp")
    cfg, state = make_config(sc), LoopState()
    q = CommandQueue(ParamServer(cfg, Encoder()), Inbound(GCS_COMMANDS))
    gcs = _gcs()
    op = FTP_OP(seq=0, session=1, opcode=OP_OpenFileRO, size=len(PARAM_PCK), req_opcode=0,
                burst_complete=0, offset=0, payload=bytearray(PARAM_PCK))
    flood = [_ftp(gcs, op), _command_long(gcs, mavlink2.MAV_CMD_GET_HOME_POSITION),
             _command_long(gcs, mavlink2.MAV_CMD_REQUEST_MESSAGE,
                           mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)] * 100
    for k in range(0, len(flood), 10):
        q.put(b"".join(flood[k:k + 10]))
    assert q.pending == 64 and q.counters["dropped_gcs_overflow"] == 300 - 64
    answered = 0
    while q.pending:
        before = q.services.counters["commands"] + q.services.counters["ftp_naks"]
        cfg, state, out, changes = q.step(cfg, state, 0)
        now = q.services.counters["commands"] + q.services.counters["ftp_naks"]
        assert now - before <= GCS_FRAMES_PER_STEP and not changes
        msgs = Decoder().feed(out)
        # one answer per frame, and AUTOPILOT_VERSION behind its ACK: never more than 2 each
        assert len(msgs) <= 2 * GCS_FRAMES_PER_STEP
        answered += sum(m.get_type() in ("COMMAND_ACK", "FILE_TRANSFER_PROTOCOL") for m in msgs)
    assert answered == 64 and q.counters["gcs_frames_handled"] == 64


# --- SYS_STATUS: a ground station's routine traffic is no drop ---------------------------------

def _heartbeats(gcs: Encoder, n: int) -> list[bytes]:
    return [gcs.encode(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4)) for _ in range(n)]


def test_a_clean_link_reports_no_drops_whatever_it_carries():
    gcs = _gcs()
    ing = Inbound(GCS_COMMANDS, datagrams=True)
    op = FTP_OP(seq=0, session=1, opcode=OP_OpenFileRO, size=len(PARAM_PCK), req_opcode=0,
                burst_complete=0, offset=0, payload=bytearray(PARAM_PCK))
    for frame in (_heartbeats(gcs, 3) + [_ftp(gcs, op), _command_long(gcs, 410),
                  gcs.encode(gcs.mav.request_data_stream_encode(1, 1, 0, 4, 1))]):
        ing.feed(frame)
    assert ing.link_counts() == LinkCounts(received=6, dropped=0, lost=0)
    assert sys_status_comm([ing.link_counts()]) == (0, 0)
