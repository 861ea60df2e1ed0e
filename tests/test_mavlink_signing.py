"""MAVLink 2 signing on an inbound link (bridge/mavlink_signing.py, ``Ingress`` with
``signing=``): what is rejected and counted, the known pymavlink weaknesses, and key files."""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import fastcrc
import pytest

from bridge.wire.ingress import Ingress
from bridge.wire.mavlink import Encoder, mavlink2, pack_frame
from bridge.wire.signing import (
    ONE_MINUTE,
    Signing,
    SigningKeyError,
    key_from_passphrase,
    load_signing_key,
    sign,
    signature_fields,
    timestamp_now,
)

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
T0 = 3_000_000_000_000  # about 2016, in 10 us units since 2015
GCS_TYPES = {"HEARTBEAT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"}


def clock_at(t: int):
    return lambda: t


def sender(t: int = T0, key: bytes = KEY, link_id: int = 0, system_id: int = 255,
           component_id: int = 190) -> Encoder:
    return Encoder(system_id=system_id, component_id=component_id, signing_key=key,
                   link_id=link_id, clock=clock_at(t))


def receiver(**kw) -> Ingress:
    """A ground station's UDP link: each feed is one datagram."""
    signing = Signing(KEY, clock=clock_at(T0), **kw.pop("signing_kw", {}))
    return Ingress(accept=kw.pop("accept", GCS_TYPES), sources=kw.pop("sources", [(255, None)]),
                   signing=signing, datagrams=kw.pop("datagrams", True), **kw)


def param_set(enc: Encoder, value: float = 1.0) -> bytes:
    return enc.encode(enc.mav.param_set_encode(1, 1, b"KP", value,
                                               mavlink2.MAV_PARAM_TYPE_REAL32))


def recrc(frame: bytes) -> bytes:
    """The same frame with its CRC made right again (the signature block left as it is)."""
    plen = frame[1]
    body = frame[:10 + plen]
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    extra = mavlink2.mavlink_map[msgid].crc_extra
    crc = fastcrc.crc16.mcrf4xx(bytes((extra,)), fastcrc.crc16.mcrf4xx(body[1:]))
    return body + crc.to_bytes(2, "little") + frame[12 + plen:]


def with_signed_flag(frame: bytes) -> bytes:
    """An unsigned frame turned into one that says it is signed, CRC recomputed."""
    b = bytearray(frame)
    b[2] |= mavlink2.MAVLINK_IFLAG_SIGNED
    return recrc(bytes(b))


def drops(ing: Ingress) -> dict[str, int]:
    d = ing.stats.as_dict()
    keys = ("unsigned", "bad_signature", "replayed", "bad_crc", "unknown_msgid",
            "wrong_source", "not_accepted_type", "truncated", "garbage_runs")
    return {k: d[k] for k in keys if d[k]}


# --- round trip --------------------------------------------------------------------------------


def test_signed_round_trip_encoder_to_ingress():
    enc, ing = sender(link_id=3), receiver()
    frames = [enc.heartbeat(), param_set(enc, 2.5), enc.heartbeat()]
    msgs = [m for f in frames for m in ing.feed(f)]
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "PARAM_SET", "HEARTBEAT"]
    assert msgs[1].param_value == 2.5
    assert all(m.get_signed() and m.get_link_id() == 3 for m in msgs)
    assert ing.stats.accepted == 3 and drops(ing) == {}
    assert ing.stream_timestamps == {(255, 190, 3): T0 + 2}


def test_on_a_serial_stream_each_signed_frame_is_delivered_as_its_last_byte_arrives():
    """A right signature proves a frame whole: no waiting for more bytes, whatever bytes the
    signature happens to contain."""
    enc, ing = sender(), receiver(datagrams=False)
    for k in range(300):
        frame = param_set(enc, float(k))
        for i in range(len(frame) - 1):
            assert ing.feed(frame[i:i + 1]) == []
        (msg,) = ing.feed(frame[-1:])
        assert msg.param_value == k
    assert ing.pending == 0 and ing.stats.accepted == 300


def test_the_flight_software_takes_a_signed_command_it_cannot_check_whole_from_its_payload():
    """The flight software has no key (the bridge checks signatures) and reads the frames the
    bridge publishes, whole frames per payload. A signature block with an STX byte among its
    last bytes could be the start of a frame cut short; read as a stream, the frame waited for
    more bytes that never came. Read as the payload it is, it is taken at once."""
    from bridge.wire.ingress import GCS_COMMANDS, Inbound
    from bridge.wire.mavlink import SIG_LEN, STX_V2
    from flightsw.node import ground_station_inbound

    enc = sender()
    frames = [param_set(enc, float(k)) for k in range(2000)]
    held = [f for f in frames if Inbound(GCS_COMMANDS).feed(f) == []]  # read as a stream
    assert len(held) >= 3 and all(STX_V2 in f[-SIG_LEN:] for f in held)
    fsw = ground_station_inbound()
    for frame in held:
        (got,) = fsw.feed(frame)
        assert got[1] == frame
    assert fsw.counters["accepted"] == len(held)


def test_encoder_timestamps_increase_while_the_clock_stands_still_or_steps_back():
    now = [T0]
    enc = Encoder(signing_key=KEY, clock=lambda: now[0])
    stamps = []
    for k in range(5):
        if k == 3:
            now[0] = T0 - 500
        stamps.append(signature_fields(enc.heartbeat())[1])
    assert stamps == [T0 + k for k in range(5)]
    now[0] = T0 + 1000
    assert signature_fields(enc.heartbeat())[1] == T0 + 1000


def test_the_default_clock_counts_10_us_since_2015():
    years = timestamp_now() / 100_000 / (365.25 * 86400)
    assert 9 < years < 40


# --- rejected and counted ----------------------------------------------------------------------


def test_unsigned_frames_are_rejected():
    ing = receiver()
    plain = Encoder(system_id=255, component_id=190)
    assert ing.feed(plain.heartbeat() + param_set(plain)) == []
    assert drops(ing) == {"unsigned": 2}


def test_wrong_key_is_a_bad_signature():
    ing = receiver()
    assert ing.feed(sender(key=OTHER_KEY).heartbeat()) == []
    assert drops(ing) == {"bad_signature": 1}


def test_tampered_payload_with_a_repaired_crc_is_a_bad_signature():
    enc, ing = sender(), receiver()
    frame = bytearray(param_set(enc, 1.0))
    frame[10] ^= 0x40  # param_value
    assert ing.feed(recrc(bytes(frame))) == []
    assert drops(ing) == {"bad_signature": 1}


@pytest.mark.parametrize("offset", [-13, -12, -7, -6, -1])  # link id, timestamp, signature
def test_tampered_signature_block_is_a_bad_signature(offset):
    """The CRC does not cover the signature block: only the signature can catch this."""
    enc, ing = sender(), receiver()
    frame = bytearray(enc.heartbeat())
    frame[offset] ^= 0x01
    assert ing.feed(bytes(frame)) == []
    assert drops(ing) == {"bad_signature": 1}


def test_a_frame_claiming_a_signature_it_lacks_is_not_accepted():
    plain = Encoder(system_id=255, component_id=190)
    ing = receiver()
    assert ing.feed(with_signed_flag(plain.heartbeat())) == []
    assert ing.stats.accepted == 0
    assert ing.stats.truncated == 1  # 13 bytes short of what it claims


def test_the_same_frame_twice_is_replayed():
    enc, ing = sender(), receiver()
    frame = enc.heartbeat()
    assert len(ing.feed(frame)) == 1
    assert ing.feed(frame) == []
    assert drops(ing) == {"replayed": 1}


def test_an_older_timestamp_on_the_stream_is_replayed():
    ing = receiver()
    assert len(ing.feed(sender(t=T0).heartbeat())) == 1
    assert ing.feed(sender(t=T0 - 100).heartbeat()) == []
    assert ing.feed(sender(t=T0).heartbeat()) == []  # equal is not newer
    assert len(ing.feed(sender(t=T0 + 1).heartbeat())) == 1
    assert drops(ing) == {"replayed": 2}


def test_streams_are_per_system_component_and_link():
    ing = receiver()
    frames = [sender(link_id=0).heartbeat(), sender(link_id=1).heartbeat(),
              sender(component_id=191).heartbeat()]
    assert len([m for f in frames for m in ing.feed(f)]) == 3
    assert set(ing.stream_timestamps) == {(255, 190, 0), (255, 190, 1), (255, 191, 0)}


def test_a_timestamp_more_than_a_minute_behind_the_local_clock_is_rejected():
    ing = receiver()
    assert ing.feed(sender(t=T0 - ONE_MINUTE - 1).heartbeat()) == []
    assert drops(ing) == {"replayed": 1}
    assert len(ing.feed(sender(t=T0 - ONE_MINUTE + 10).heartbeat())) == 1


def test_an_accepted_later_timestamp_moves_the_local_clock():
    ing = receiver()
    ahead = T0 + 10 * ONE_MINUTE  # a peer whose clock is ahead: the spec allows it
    assert len(ing.feed(sender(t=ahead).heartbeat())) == 1
    assert ing.signing_timestamp == ahead
    # another stream at our own clock is now more than a minute behind
    assert ing.feed(sender(t=T0, component_id=5).heartbeat()) == []
    assert drops(ing) == {"replayed": 1}


def test_optional_limit_on_timestamps_ahead():
    ing = receiver(signing_kw={"max_ahead": ONE_MINUTE})
    assert ing.feed(sender(t=T0 + 2 * ONE_MINUTE).heartbeat()) == []
    assert drops(ing) == {"replayed": 1}
    assert len(ing.feed(sender(t=T0 + ONE_MINUTE // 2).heartbeat())) == 1


# --- weakness (a): only an accepted frame moves a timestamp ------------------------------------

FAR_FUTURE = T0 + 50 * 365 * 86400 * 100_000  # within the 48 bits


@pytest.mark.parametrize("poison", ["bad_signature", "bad_crc", "not_accepted_type",
                                    "wrong_source", "unknown_msgid"])
def test_a_rejected_frame_with_a_far_future_timestamp_does_not_poison_the_stream(poison):
    ing = receiver()
    good = sender(t=T0)
    assert len(ing.feed(good.heartbeat())) == 1
    future = sender(t=FAR_FUTURE)
    if poison == "bad_signature":
        bad = sender(t=FAR_FUTURE, key=OTHER_KEY).heartbeat()
    elif poison == "bad_crc":
        b = bytearray(future.heartbeat())
        b[12] ^= 0x10
        bad = bytes(b)
    elif poison == "not_accepted_type":
        bad = future.encode(future.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    elif poison == "wrong_source":
        bad = sender(t=FAR_FUTURE, system_id=42).heartbeat()
    else:
        bad = pack_frame(40_000, b"\x01\x02", system_id=255, component_id=190, crc_extra=0,
                         signing_key=KEY, timestamp=FAR_FUTURE)
    assert ing.feed(bad) == []
    assert drops(ing) == {poison: 1}
    assert ing.stream_timestamps == {(255, 190, 0): T0}
    assert ing.signing_timestamp == T0
    # later genuine frames, on the same stream and on a new one, still get through
    assert len(ing.feed(good.heartbeat())) == 1
    assert len(ing.feed(sender(t=T0, component_id=7).heartbeat())) == 1
    assert ing.stats.replayed == 0


def test_a_bad_frame_inside_a_datagram_does_not_poison_the_frames_after_it():
    ing = receiver()
    good = sender(t=T0)
    forged = sender(t=FAR_FUTURE, key=OTHER_KEY)
    msgs = ing.feed(good.heartbeat() + forged.heartbeat() + good.heartbeat() + good.heartbeat())
    assert len(msgs) == 3
    assert drops(ing) == {"bad_signature": 1}


# --- weakness (b): unknown ids never bypass the check ------------------------------------------


@pytest.mark.parametrize("signed_with", [None, KEY, OTHER_KEY])
def test_an_unknown_message_id_is_dropped_signed_or_not(signed_with):
    ing = receiver(accept=None, sources=None)
    frame = pack_frame(40_000, b"\x05\x06\x07", system_id=255, component_id=190, crc_extra=0,
                       signing_key=signed_with, timestamp=T0 + 5)
    assert ing.feed(frame) == []
    assert drops(ing) == {"unknown_msgid": 1}
    assert ing.stream_timestamps == {}


def test_an_unknown_message_id_is_dropped_without_signing_too():
    ing = Ingress()
    frame = pack_frame(40_000, b"\x05", crc_extra=0)
    assert ing.feed(frame) == [] and ing.stats.unknown_msgid == 1


# --- weakness (c): what may pass unsigned is not what may pass forged --------------------------


def test_unsigned_types_pass_unsigned_but_never_with_a_wrong_signature():
    ing = receiver(signing_kw={"unsigned_types": {"HEARTBEAT"}})
    plain = Encoder(system_id=255, component_id=190)
    assert [m.get_type() for m in ing.feed(plain.heartbeat())] == ["HEARTBEAT"]
    assert ing.feed(param_set(plain)) == []  # a command: must be signed
    assert ing.feed(sender(key=OTHER_KEY).heartbeat()) == []
    assert drops(ing) == {"unsigned": 1, "bad_signature": 1}


def test_signing_does_not_rest_on_pymavlink_signing_state():
    """pymavlink's allow_unsigned_callback on the decoding object has no say."""
    ing = receiver()
    ing._mav.signing.allow_unsigned_callback = lambda mav, msgid: True
    plain = Encoder(system_id=255, component_id=190)
    assert ing.feed(param_set(plain)) == []
    assert ing.feed(sender(key=OTHER_KEY).heartbeat()) == []
    assert drops(ing) == {"unsigned": 1, "bad_signature": 1}


def test_sign_matches_the_spec_formula():
    unsigned = pack_frame(0, bytes(9), signing_key=None)
    b = bytearray(unsigned)
    b[2] = mavlink2.MAVLINK_IFLAG_SIGNED
    body = recrc(bytes(b))
    frame = sign(KEY, body, 7, 123456)
    assert frame[-13] == 7 and signature_fields(frame) == (7, 123456)
    assert frame[-6:] == hashlib.sha256(KEY + frame[:-6]).digest()[:6]
    # and pymavlink, given the key, agrees
    mav = mavlink2.MAVLink(None)
    mav.signing.secret_key = KEY
    assert mav.decode(bytearray(frame)).get_signed()


# --- key files ---------------------------------------------------------------------------------


def test_a_hex_key_file_loads(tmp_path):
    p = tmp_path / "gcs.key"
    p.write_text(KEY.hex().upper() + "\n")
    assert load_signing_key(p) == KEY


@pytest.mark.parametrize(("content", "says"), [
    (b"", "empty"),
    (b"  \n", "empty"),
    (KEY.hex()[:-2].encode(), "62 characters"),
    (b"zz" + KEY.hex()[2:].encode(), "not hexadecimal"),
    (KEY, "expected 64 hex characters"),  # raw 32 bytes: not this format
    (b"\xff\xfe" * 32, "not text"),
    (bytes(32).hex().encode(), "all zeros"),
])
def test_a_malformed_key_file_is_an_error_naming_the_file(tmp_path, content, says):
    p = tmp_path / "bad.key"
    p.write_bytes(content)
    with pytest.raises(SigningKeyError, match=says) as e:
        load_signing_key(p)
    assert str(p) in str(e.value)


def test_a_missing_key_file_is_an_error_naming_it(tmp_path):
    p = tmp_path / "nowhere.key"
    with pytest.raises(SigningKeyError, match="no such file") as e:
        load_signing_key(p)
    assert str(p) in str(e.value)


def test_a_directory_is_not_a_key_file(tmp_path):
    with pytest.raises(SigningKeyError, match="directory"):
        load_signing_key(tmp_path)


NOBODY = 65534


def _load_as_nobody(p) -> str:
    """``load_signing_key(p)`` in a forked child that has given up root (root reads a file
    whatever its mode): the error it raised, as text."""
    r, w = os.pipe()
    child = os.fork()
    if child == 0:  # pragma: no cover - the child's result comes back through the pipe
        try:
            os.close(r)
            os.setgid(NOBODY)
            os.setuid(NOBODY)
            try:
                load_signing_key(p)
                said = "read it"
            except SigningKeyError as e:
                said = f"SigningKeyError: {e}"
            except BaseException as e:  # noqa: BLE001 - anything else is the test's failure
                said = f"{type(e).__name__}: {e}"
            os.write(w, said.encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        said = f.read().decode()
    os.waitpid(child, 0)
    return said


def test_a_key_file_without_read_permission_is_an_error(tmp_path):
    # a directory every user may enter, so that only the file's own mode refuses
    d = Path(tempfile.mkdtemp(prefix="arc-key-"))
    try:
        d.chmod(0o755)
        p = d / "secret.key"
        p.write_text(KEY.hex())
        p.chmod(0)
        if os.geteuid() == 0:
            said = _load_as_nobody(p)
        else:
            try:
                load_signing_key(p)
                said = "read it"
            except SigningKeyError as e:
                said = f"SigningKeyError: {e}"
        assert said == f"SigningKeyError: signing key file {p}: cannot read it (Permission denied)"
    finally:
        shutil.rmtree(d)


def _unreadable(tmp_path, how: str):
    p = tmp_path / "secret.key"
    if how == "symlink loop":  # ELOOP, for root too
        p.symlink_to(p)
    else:  # a path through a file: ENOTDIR
        p.write_text(KEY.hex())
        p = p / "key"
    return p


@pytest.mark.parametrize("how", ["symlink loop", "not a directory"])
def test_an_unreadable_key_file_is_an_error(tmp_path, how):
    p = _unreadable(tmp_path, how)
    with pytest.raises(SigningKeyError, match="cannot read it") as e:
        load_signing_key(p)
    assert str(p) in str(e.value)


def test_passphrase_key_is_sha256_as_mavproxy_makes_it():
    assert key_from_passphrase("correct horse") == hashlib.sha256(b"correct horse").digest()


def test_signing_config_wants_32_bytes():
    with pytest.raises(ValueError, match="32 bytes"):
        Signing(b"short")
    with pytest.raises(ValueError, match="32 bytes"):
        Encoder(signing_key=b"short")


def test_a_signed_frame_cut_in_its_signature_block_is_truncated_and_the_next_gets_through():
    enc, ing = sender(), receiver()
    cut = enc.heartbeat()[:-5]
    good = enc.heartbeat()
    assert [bytes(m.get_msgbuf()) for m in ing.feed(cut + good) + ing.end()] == [good]
    assert drops(ing) == {"truncated": 1}
