"""Unit tests of the MAVLink 2 encoding of the fin command (bridge/wire/mavlink.py), with
real pymavlink frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.wire import mavlink as mc
from bridge.wire.contract import float32
from bridge.wire.ingress import Decoder, LinkStats
from bridge.wire.mavlink import Encoder, fin_command_of, mavlink2, pwm_us

MAX_RAD = math.radians(10.0)


def seq_of(frame: bytes) -> int:
    assert frame[0] == mavlink2.PROTOCOL_MARKER_V2
    return frame[4]


def split_frames(data: bytes) -> list[bytes]:
    """Cut a buffer of unsigned MAVLink 2 frames into frames, by their length fields."""
    out = []
    while data:
        n = mavlink2.HEADER_LEN_V2 + data[1] + 2
        out.append(data[:n])
        data = data[n:]
    return out


# --- fin command -------------------------------------------------------------------------------


def test_fin_command_is_actuator_output_status_then_servo_output_raw():
    raw = Encoder().fin_command(123_456_789, [0.01, -0.02], MAX_RAD)
    msgs = Decoder().feed(raw)
    assert [m.get_type() for m in msgs] == ["ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW"]
    assert len(split_frames(raw)) == 2


def test_fin_command_of_returns_time_and_fins_as_float32():
    fins = [0.1, -0.123456789, 1e-9]
    msgs = Decoder().feed(Encoder().fin_command(16_250_000, fins, MAX_RAD))
    time_usec, got = fin_command_of(msgs[0])
    assert time_usec == 16_250_000
    assert len(got) == 3
    assert got == [float32(f) for f in fins]
    assert got == [float(np.float32(f)) for f in fins]
    assert got[0] != 0.1  # really rounded to float32


def test_actuator_output_status_fields():
    msg = Decoder().feed(Encoder().fin_command(5, [0.05, -0.05], MAX_RAD))[0]
    assert msg.active == 0b11
    assert len(msg.actuator) == mc.N_ACTUATORS
    assert list(msg.actuator[2:]) == [0.0] * (mc.N_ACTUATORS - 2)
    hdr = msg.get_header()
    assert hdr.srcSystem == mc.SYSTEM_ID
    assert hdr.srcComponent == mc.COMPONENT_ID == mavlink2.MAV_COMP_ID_AUTOPILOT1


def test_fin_values_already_float32_travel_exactly():
    fins = [float32(x) for x in (0.17453292, -0.0001, 0.0)]
    msg = Decoder().feed(Encoder().fin_command(1, fins, MAX_RAD))[0]
    assert fin_command_of(msg)[1] == fins


def test_fin_command_of_ignores_other_messages():
    enc = Encoder()
    msgs = Decoder().feed(enc.heartbeat() + enc.fin_command(1, [0.0], MAX_RAD))
    assert fin_command_of(msgs[0]) is None  # HEARTBEAT
    assert fin_command_of(msgs[2]) is None  # SERVO_OUTPUT_RAW
    assert fin_command_of(msgs[1]) == (1, [0.0])


def test_large_time_usec_survives_in_actuator_status_and_wraps_in_servo_raw():
    t = 2**40 + 12345
    msgs = Decoder().feed(Encoder().fin_command(t, [0.0], MAX_RAD))
    assert msgs[0].time_usec == t
    assert msgs[1].time_usec == t & 0xFFFFFFFF == 12345


# --- PWM ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("fin", "us"),
    [
        (0.0, 1500),
        (-0.0, 1500),
        (MAX_RAD, 2000),
        (-MAX_RAD, 1000),
        (MAX_RAD / 2, 1750),
        (-MAX_RAD / 2, 1250),
        (MAX_RAD / 10, 1550),
        (2 * MAX_RAD, 2000),
        (-5 * MAX_RAD, 1000),
        (1e9, 2000),
    ],
)
def test_pwm_mapping(fin, us):
    assert pwm_us(fin, MAX_RAD) == us
    assert type(pwm_us(fin, MAX_RAD)) is int


def test_pwm_is_monotonic_and_within_range():
    values = [pwm_us(x, MAX_RAD) for x in np.linspace(-2 * MAX_RAD, 2 * MAX_RAD, 1001)]
    assert all(b >= a for a, b in zip(values, values[1:], strict=False))
    assert min(values) == 1000 and max(values) == 2000


def test_servo_output_raw_carries_pwm_of_each_fin():
    fins = [MAX_RAD, -MAX_RAD / 2, 0.0]
    msg = Decoder().feed(Encoder().fin_command(7, fins, MAX_RAD))[1]
    assert (msg.servo1_raw, msg.servo2_raw, msg.servo3_raw) == (2000, 1250, 1500)
    assert [getattr(msg, f"servo{i}_raw") for i in range(4, 9)] == [0] * 5
    assert msg.port == 0


def test_servo_output_raw_clamps_beyond_the_limit():
    msg = Decoder().feed(Encoder().fin_command(7, [3 * MAX_RAD, -3 * MAX_RAD], MAX_RAD))[1]
    assert (msg.servo1_raw, msg.servo2_raw) == (2000, 1000)


# --- heartbeat ---------------------------------------------------------------------------------


@pytest.mark.parametrize("armed", [True, False])
def test_heartbeat_is_a_rocket(armed):
    (msg,) = Decoder().feed(Encoder().heartbeat(armed=armed))
    assert msg.get_type() == "HEARTBEAT"
    assert msg.type == mavlink2.MAV_TYPE_ROCKET
    assert msg.autopilot == mavlink2.MAV_AUTOPILOT_GENERIC
    assert msg.system_status == mavlink2.MAV_STATE_ACTIVE
    assert bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED) is armed
    assert msg.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert msg.get_srcSystem() == mc.SYSTEM_ID


def test_encoder_ids_are_configurable():
    (msg,) = Decoder().feed(Encoder(system_id=42, component_id=7).heartbeat())
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (42, 7)


# --- sequence numbers --------------------------------------------------------------------------


def test_sequence_number_advances_by_one_per_frame():
    enc = Encoder()
    frames = []
    for k in range(200):
        frames += split_frames(enc.fin_command(k, [0.01], MAX_RAD))
        if k % 10 == 0:
            frames.append(enc.heartbeat())
    seqs = [seq_of(f) for f in frames]
    assert seqs == [k % 256 for k in range(len(frames))]
    assert len(frames) > 256  # wrapped at least once


def test_decoder_sees_no_gaps_over_many_encodes():
    enc, dec = Encoder(), Decoder()
    n = 0
    for k in range(400):
        msgs = dec.feed(enc.fin_command(k * 10_000, [0.01 * k % 0.17], MAX_RAD))
        n += len(msgs)
        if k % 100 == 0:
            n += len(dec.feed(enc.heartbeat()))
    assert n == 2 * 400 + 4
    assert dec.stats.frames == n
    assert dec.stats.seq_gaps == 0
    assert dec.stats.duplicates == 0
    assert dec.stats.bad_frames == 0


def test_decoder_counts_skipped_frames_as_gaps():
    enc, dec = Encoder(), Decoder()
    sent = [enc.heartbeat() for _ in range(20)]
    skipped = {3, 4, 5, 11, 19}
    for k, frame in enumerate(sent):
        if k not in skipped:
            dec.feed(frame)
    # frame 19 is the last: its loss is not visible yet
    assert dec.stats.seq_gaps == 4
    assert dec.stats.frames == 15
    dec.feed(enc.heartbeat())
    assert dec.stats.seq_gaps == 5


def test_decoder_counts_gaps_across_the_wrap():
    enc, dec = Encoder(), Decoder()
    frames = [enc.heartbeat() for _ in range(260)]
    dec.feed(frames[250])
    dec.feed(frames[258])  # seq 250 -> 2: 7 lost across 255 -> 0
    assert (seq_of(frames[250]), seq_of(frames[258])) == (250, 2)
    assert dec.stats.seq_gaps == 7


def test_decoder_counts_duplicates():
    enc, dec = Encoder(), Decoder()
    frame = enc.heartbeat()
    dec.feed(frame)
    dec.feed(frame)
    assert dec.stats.duplicates == 1
    assert dec.stats.seq_gaps == 0
    assert dec.stats.frames == 2


def test_sequence_is_tracked_per_sender():
    a, b, dec = Encoder(system_id=1), Encoder(system_id=2), Decoder()
    for _ in range(10):
        dec.feed(a.heartbeat())
        dec.feed(b.heartbeat() + b.heartbeat())
    assert dec.stats.seq_gaps == 0
    assert dec.stats.frames == 30


def test_decoder_without_seq_tracking_counts_no_gaps():
    enc, dec = Encoder(), Decoder(track_seq=False)
    frames = [enc.heartbeat() for _ in range(10)]
    for frame in frames[::3]:
        assert len(dec.feed(frame)) == 1
    assert dec.stats.seq_gaps == 0
    assert dec.stats.frames == 4


# --- bad data ----------------------------------------------------------------------------------


def test_garbage_between_frames_is_counted_and_skipped():
    enc, dec = Encoder(), Decoder()
    before = enc.fin_command(1, [0.02], MAX_RAD)
    after = enc.fin_command(2, [-0.02], MAX_RAD)
    msgs = dec.feed(before + b"this is not mavlink\x00\x01\x02" + after)
    assert [m.get_type() for m in msgs] == ["ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW"] * 2
    assert fin_command_of(msgs[0]) == (1, [float32(0.02)])
    assert fin_command_of(msgs[2]) == (2, [float32(-0.02)])
    assert dec.stats.bad_frames >= 1
    assert dec.stats.frames == 4
    assert dec.stats.seq_gaps == 0


@pytest.mark.parametrize("offset", [10, 12, 17, -2, -1])  # payload bytes and the CRC itself
def test_corrupted_crc_is_counted_and_neighbours_still_decode(offset):
    enc, dec = Encoder(), Decoder()
    before = enc.heartbeat()
    status, servo = split_frames(enc.fin_command(3, [0.05], MAX_RAD))
    bad = bytearray(status)
    bad[offset] ^= 0x5A
    after = enc.fin_command(4, [0.06], MAX_RAD)
    msgs = dec.feed(before + bytes(bad) + servo + after)
    types = [m.get_type() for m in msgs]
    assert types == ["HEARTBEAT", "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS",
                     "SERVO_OUTPUT_RAW"]
    assert fin_command_of(msgs[2]) == (4, [float32(0.06)])
    assert dec.stats.bad_frames == 1
    assert dec.stats.frames == 4
    assert dec.stats.seq_gaps == 1  # the corrupted frame is also a lost one


def test_truncated_frame_at_the_end_is_not_a_message():
    enc, dec = Encoder(), Decoder()
    whole = enc.heartbeat()
    cut = split_frames(enc.fin_command(1, [0.0], MAX_RAD))[0][:-3]
    msgs = dec.feed(whole + cut)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert dec.stats.frames == 1


def test_empty_feed_returns_nothing():
    dec = Decoder()
    assert dec.feed(b"") == []
    assert dec.feed_first(b"") == []
    assert dec.stats == LinkStats()


# --- feed_first --------------------------------------------------------------------------------


def test_feed_first_parses_only_the_first_frame():
    enc, dec = Encoder(), Decoder()
    payload = enc.fin_command(99, [0.03, -0.03], MAX_RAD) + enc.heartbeat()
    msgs = dec.feed_first(payload)
    assert [m.get_type() for m in msgs] == ["ACTUATOR_OUTPUT_STATUS"]
    assert fin_command_of(msgs[0]) == (99, [float32(0.03), float32(-0.03)])
    assert dec.stats.frames == 1
    assert dec.stats.bad_frames == 0


def test_feed_first_over_many_payloads_leaves_no_state_behind():
    enc, dec = Encoder(), Decoder(track_seq=False)
    for k in range(50):
        msgs = dec.feed_first(enc.fin_command(k, [0.001 * k], MAX_RAD) + enc.heartbeat())
        assert len(msgs) == 1
        assert fin_command_of(msgs[0]) == (k, [float32(0.001 * k)])
    assert dec.stats.frames == 50


def test_feed_first_of_a_single_frame_is_that_frame():
    enc, dec = Encoder(), Decoder()
    msgs = dec.feed_first(enc.heartbeat())
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]


# --- the command frames packed without pymavlink, held to pymavlink -------------------------


def _random_commands(rng, k: int):
    n = int(rng.integers(1, 17))
    values = [float(v) for v in rng.normal(0.0, 0.3, n)]
    if k % 7 == 0:  # the edges: zeros (trailing-zero truncation), stops, non-finite
        values = [0.0] * n if k % 2 else [math.nan, math.inf, -math.inf, 0.5][: n] or [0.0]
    limits = [float(x) for x in rng.uniform(0.01, 1.0, len(values))]
    time_usec = int(rng.integers(0, 2**63)) if k % 3 else int(rng.integers(0, 2**32))
    return time_usec, values, limits


def test_fast_command_frames_are_the_bytes_pymavlink_makes():
    """3,000 random commands (1 to 16 actuators, large times, zeros, NaN, inf): our packing of
    ACTUATOR_OUTPUT_STATUS and SERVO_OUTPUT_RAW is pymavlink's, byte for byte, sequence
    numbers across the wrap included."""
    rng = np.random.default_rng(11)
    ours = Encoder(system_id=3, component_id=7)
    ref = mavlink2.MAVLink(None, srcSystem=3, srcComponent=7)
    for k in range(3000):
        t, values, limits = _random_commands(rng, k)
        got = ours.actuator_command(t, values, limits)
        n = len(values)
        servos = [pwm_us(v, lim) for v, lim in zip(values, limits, strict=True)][:8]
        servos += [0] * (8 - len(servos))
        a = ref.actuator_output_status_encode(t, (1 << n) - 1, values + [0.0] * (32 - n))
        want = a.pack(ref)
        ref.seq = (ref.seq + 1) % 256
        b = ref.servo_output_raw_encode(t & 0xFFFFFFFF, 0, *servos)
        want += b.pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert got == want, (k, t, values)


def test_fast_reads_of_the_command_frames_equal_pymavlink_s():
    """The plant's ``fin_frame_of`` and the recorder's ``command_fields_of`` read what
    pymavlink decodes, on the same random frames."""
    import msgspec

    from bridge.recorder import mavlink_json

    rng = np.random.default_rng(12)
    enc = Encoder()
    for k in range(1500):
        t, values, limits = _random_commands(rng, k)
        a, b = split_frames(enc.actuator_command(t, values, limits))
        ma, mb = Decoder().feed(a + b)
        assert fin_frame_of_pymavlink(ma) == _nan_safe(mc.fin_frame_of(a)), k
        assert mc.fin_frame_of(b) is None
        for frame, msg in ((a, ma), (b, mb)):
            name, fields = mc.command_fields_of(frame)
            assert name == msg.get_type()
            assert msgspec.json.encode(fields) == mavlink_json(msg), (k, name)


def fin_frame_of_pymavlink(msg):
    cmd = fin_command_of(msg)
    return cmd[0], tuple(_nan_safe_values(cmd[1]))


def _nan_safe_values(values):
    return ["nan" if v != v else v for v in values]


def _nan_safe(cmd):
    return cmd[0], tuple(_nan_safe_values(cmd[1]))


def test_fast_reads_refuse_what_is_not_a_whole_good_unsigned_command_frame():
    """Anything else goes to the full decoder, which counts it: a flipped bit anywhere, a
    frame cut short or with a byte too many, a signed frame, another message."""
    enc = Encoder()
    a, b = split_frames(enc.actuator_command(1234, [0.1, -0.2], [0.3, 0.3]))
    assert mc.fin_frame_of(a) is not None and mc.command_fields_of(b) is not None
    for frame in (a, b):
        for i in range(len(frame)):
            bad = bytearray(frame)
            bad[i] ^= 0x10
            assert mc.command_fields_of(bytes(bad)) is None, i
            assert mc.fin_frame_of(bytes(bad)) is None, i
        assert mc.command_fields_of(frame[:-1]) is None
        assert mc.command_fields_of(frame + b"\0") is None
    assert mc.fin_frame_of(a[:5]) is None and mc.command_fields_of(b"") is None
    assert mc.command_fields_of(enc.heartbeat()) is None
    signed = Encoder(signing_key=bytes(range(32)))
    s, _ = [f for f in _split_signed(signed.actuator_command(1, [0.1], [0.3]))]
    assert mc.fin_frame_of(s) is None and mc.command_fields_of(s) is None


def _split_signed(data: bytes) -> list[bytes]:
    return [f for _, f in mc.split_frames(data)]


def test_frames_read_without_the_decoder_are_counted_and_sequence_watched_as_fed():
    """The recorder reads the command frames itself and tells the decoder (``count_read``):
    its figures are those of a decoder fed every frame, a lost frame's gap and a repeated
    frame included."""
    enc = Encoder()
    frames = [f for k in range(300) for f in split_frames(
        enc.actuator_command(1000 * k, [0.01 * k, -0.02], [0.3, 0.3]))]
    frames += [enc.heartbeat()]
    frames = frames[:100] + frames[101:] + [frames[-1]]  # one lost, one repeated
    fed, told = Decoder(), Decoder()
    for f in frames:
        fed.feed(f)
        if mc.command_fields_of(f) is not None:
            told.count_read(f)
        else:
            told.feed(f)
    assert told.stats == fed.stats
    assert fed.stats.seq_gaps == 1 and fed.stats.duplicates == 1
    assert told.ingress.stats == fed.ingress.stats  # frames, their bytes, losses by source


def test_frames_read_without_the_decoder_are_watched_per_sender():
    """Three senders whose sequence numbers interleave: each is watched on its own, by its
    (system, component), whichever way its frames came in."""
    one, two, three = Encoder(1, 1), Encoder(1, 240), Encoder(2, 1)
    frames = []
    for k in range(20):
        frames += split_frames(three.actuator_command(1000 * k, [0.03, 0.0], [0.3, 0.3]))
        frames += split_frames(one.actuator_command(1000 * k, [0.01, 0.0], [0.3, 0.3]))
        frames += split_frames(two.actuator_command(1000 * k, [0.02, 0.0], [0.3, 0.3]))
    fed, told = Decoder(), Decoder()
    for f in frames:
        fed.feed(f)
        told.count_read(f)
    assert told.ingress.stats == fed.ingress.stats
    assert fed.stats.seq_gaps == 0 and fed.ingress.stats.frames == 120
