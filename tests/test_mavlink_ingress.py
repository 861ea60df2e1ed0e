"""Unit tests of the inbound MAVLink filter (bridge/wire/ingress.py, ``Ingress``): each kind of
bad input counted once and dropped, the valid frames around it delivered, whatever the read
boundaries. Real pymavlink frames; no sockets (the parser layer is pure logic)."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from bridge.wire.ingress import (
    FRAME_DROPS,
    Decoder,
    Ingress,
    IngressStats,
    LinkCounts,
    sys_status_comm,
)
from bridge.wire.mavlink import Encoder, mavlink2, pack_frame

GCS_TYPES = {"HEARTBEAT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"}
GCS = [(255, None)]  # any component of system 255
COUNTERS = ("accepted", "garbage_bytes", "garbage_runs", "truncated", "bad_crc",
            "unknown_msgid", "wrong_source", "not_accepted_type", "unsigned", "bad_signature",
            "replayed", "seq_gaps", "duplicates", "undecodable")


def gcs() -> Encoder:
    return Encoder(system_id=255, component_id=190)


def param_set(enc: Encoder, value: float = 3.0) -> bytes:
    return enc.encode(enc.mav.param_set_encode(1, 1, b"KP", value,
                                               mavlink2.MAV_PARAM_TYPE_REAL32))


def check_books(ing: Ingress) -> None:
    """The invariant: every byte and every delimited frame is accounted for exactly once."""
    st = ing.stats
    assert st.frames == st.accepted + sum(getattr(st, k) for k in FRAME_DROPS)
    assert st.bytes_in == st.frame_bytes + st.garbage_bytes + ing.pending


def nonzero_drops(st: IngressStats) -> dict[str, int]:
    return {k: getattr(st, k) for k in (*FRAME_DROPS, "garbage_runs") if getattr(st, k)}


def raw(msgs) -> list[bytes]:
    return [bytes(m.get_msgbuf()) for m in msgs]


def feed_whole(ing: Ingress, data: bytes) -> list:
    return ing.feed(data) + ing.end()


def feed_bytewise(ing: Ingress, data: bytes) -> list:
    out = []
    for k in range(len(data)):
        out += ing.feed(data[k:k + 1])
    return out + ing.end()


# --- the counters ------------------------------------------------------------------------------


def test_every_counter_is_there_at_zero_from_the_start():
    ing = Ingress(accept=GCS_TYPES, sources=GCS)
    d = ing.stats.as_dict()
    for name in COUNTERS:
        assert d[name] == 0
    assert ing.sys_status_comm() == (0, 0)
    check_books(ing)


def test_an_unknown_type_name_is_an_error_naming_it():
    with pytest.raises(ValueError, match="PARAM_SETT"):
        Ingress(accept={"HEARTBEAT", "PARAM_SETT"})


# --- each kind of bad input, between valid frames ----------------------------------------------


def _flip(frame: bytes, k: int, mask: int = 0x5A) -> bytes:
    b = bytearray(frame)
    b[k] ^= mask
    return bytes(b)


def _with_len(frame: bytes, n: int) -> bytes:
    b = bytearray(frame)
    b[1] = n
    return bytes(b)


def junk_cases():
    """(name, junk bytes, expected non-zero drop counters), from a ground station's encoder
    whose other frames come before and after."""
    enc = gcs()
    hb = enc.heartbeat()
    ps = param_set(enc)
    fc = Encoder()  # the flight computer's types, from system 1: not a ground station
    return [
        ("text", b"this is not mavlink at all", {"garbage_runs": 1}),
        ("stx with unknown incompat flags", b"\xfd\x05\x80\x00\x00\x00\x00", {"garbage_runs": 1}),
        ("payload byte flipped", _flip(ps, 14), {"bad_crc": 1}),
        ("crc byte flipped", _flip(hb, len(hb) - 1), {"bad_crc": 1}),
        ("msgid byte flipped to another known id", _flip(hb, 7, 0x01), {"bad_crc": 1}),
        ("length made longer", _with_len(hb, 200), {"truncated": 1}),
        ("cut short", ps[:15], {"truncated": 1}),
        ("header only", ps[:10], {"truncated": 1}),
        ("three bytes of a frame", ps[:3], {"truncated": 1}),
        ("unknown message id", pack_frame(40_000, b"\x01\x02\x03", system_id=255,
                                          crc_extra=0), {"unknown_msgid": 1}),
        ("wrong source", Encoder(system_id=7, component_id=190).heartbeat(),
         {"wrong_source": 1}),
        ("type not accepted", gcs().encode(gcs().mav.command_long_encode(
            1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)),
         {"not_accepted_type": 1}),
        ("flight computer's frame", fc.heartbeat(), {"wrong_source": 1}),
    ]


CASES = junk_cases()


@pytest.mark.parametrize(("name", "junk", "expected"), CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("feed", [feed_whole, feed_bytewise], ids=["whole", "bytewise"])
def test_bad_input_is_counted_once_and_neighbours_get_through(name, junk, expected, feed):
    enc = gcs()
    before = [enc.heartbeat(), param_set(enc, 1.0)]
    after = [param_set(enc, 2.0), enc.heartbeat(), enc.encode(
        enc.mav.param_request_read_encode(1, 1, b"KI", -1))]
    ing = Ingress(accept=GCS_TYPES, sources=GCS)
    msgs = feed(ing, b"".join(before) + junk + b"".join(after))
    assert raw(msgs) == before + after
    assert nonzero_drops(ing.stats) == expected
    assert ing.stats.accepted == 5
    check_books(ing)


@pytest.mark.parametrize(("name", "junk", "expected"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_in_its_own_datagram_is_counted_and_leaves_nothing_behind(name, junk,
                                                                             expected):
    enc = gcs()
    ing = Ingress(accept=GCS_TYPES, sources=GCS, datagrams=True)
    hb = enc.heartbeat()
    assert raw(ing.feed(hb)) == [hb]
    assert ing.feed(junk) == []
    assert ing.pending == 0
    assert nonzero_drops(ing.stats) == expected
    good = param_set(enc)
    assert raw(ing.feed(good)) == [good]
    check_books(ing)


def test_a_shortened_length_drops_the_frame_and_its_tail_is_garbage():
    enc = gcs()
    hb, ps = enc.heartbeat(), param_set(enc)
    ing = Ingress(accept=GCS_TYPES, sources=GCS)
    msgs = feed_whole(ing, hb + _with_len(ps, 3) + hb)
    assert len(msgs) == 2
    assert nonzero_drops(ing.stats) == {"bad_crc": 1, "garbage_runs": 1}
    check_books(ing)


def test_two_bytes_of_a_frame_before_another_are_garbage():
    """STX, length, and then the next frame's STX where the flags belong: no frame can start
    so, which is what the scanner needs to know to call it truncated."""
    enc = gcs()
    hb = enc.heartbeat()
    ing = Ingress()
    assert raw(feed_whole(ing, hb[:2] + hb)) == [hb]
    assert nonzero_drops(ing.stats) == {"garbage_runs": 1} and ing.stats.garbage_bytes == 2


def test_a_frame_cut_short_by_the_end_of_a_datagram_is_truncated_at_once():
    enc = gcs()
    ing = Ingress(accept=GCS_TYPES, datagrams=True)
    hb = enc.heartbeat()
    assert len(ing.feed(hb + hb[:-4])) == 1
    assert ing.stats.truncated == 1 and ing.pending == 0


def test_on_a_stream_an_incomplete_frame_waits_for_its_bytes():
    enc = gcs()
    ing = Ingress(accept=GCS_TYPES)
    hb = enc.heartbeat()
    assert ing.feed(hb[:7]) == []
    assert ing.pending == 7 and ing.stats.truncated == 0
    assert raw(ing.feed(hb[7:])) == [hb]
    assert ing.end() == [] and ing.stats.truncated == 0


def test_end_of_stream_truncates_what_is_left():
    ing = Ingress()
    ing.feed(gcs().heartbeat()[:9])
    assert ing.end() == []
    assert ing.stats.truncated == 1 and ing.pending == 0
    check_books(ing)


def test_mavlink1_frames_are_garbage_and_what_follows_gets_through():
    enc = gcs()
    v1 = enc.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(enc.mav, force_mavlink1=True)
    assert v1[0] == mavlink2.PROTOCOL_MARKER_V1
    hb = enc.heartbeat()
    ing = Ingress(accept=GCS_TYPES, sources=GCS)
    assert raw(feed_bytewise(ing, hb + v1 + hb)) == [hb, hb]
    assert nonzero_drops(ing.stats) == {"garbage_runs": 1}
    assert ing.stats.garbage_bytes == len(v1)


def test_any_component_of_a_system_or_one_exact_source():
    frames = {(s, c): Encoder(system_id=s, component_id=c).heartbeat()
              for s, c in [(255, 0), (255, 190), (1, 1), (1, 2), (9, 9)]}
    ing = Ingress(sources=[(255, None), (1, 1)])
    got = [(m.get_srcSystem(), m.get_srcComponent()) for m in
           feed_whole(ing, b"".join(frames.values()))]
    assert got == [(255, 0), (255, 190), (1, 1)]
    assert ing.stats.wrong_source == 2


def test_a_valid_frame_hidden_in_a_bad_ones_claimed_length_is_found():
    """An STX inside a corrupted frame's bytes that starts a valid frame ends the bad one."""
    enc = gcs()
    hb = enc.heartbeat()
    inner = enc.heartbeat()
    outer = bytearray(param_set(enc))
    outer[1] = 255  # claims far more than it has
    ing = Ingress(accept=GCS_TYPES)
    msgs = feed_whole(ing, hb + bytes(outer) + inner + b"\x00" * 300 + hb)
    assert raw(msgs) == [hb, inner, hb]
    assert ing.stats.truncated == 1 and ing.stats.garbage_runs == 1


# --- sequence numbers --------------------------------------------------------------------------


def test_lost_frames_are_counted_per_source():
    a, b = Encoder(system_id=255, component_id=190), Encoder(system_id=255, component_id=1)
    fa = [a.heartbeat() for _ in range(10)]
    fb = [b.heartbeat() for _ in range(10)]
    ing = Ingress(accept=GCS_TYPES, sources=GCS)
    for k in range(10):
        if k not in (3, 4):
            ing.feed(fa[k])
        if k != 6:
            ing.feed(fb[k])
    assert ing.stats.seq_gaps == 3
    assert ing.stats.lost_by_source == {(255, 190): 2, (255, 1): 1}
    assert ing.stats.as_dict()["lost_255_190"] == 2


def test_a_corrupted_frame_also_shows_as_a_lost_one_and_a_duplicate_is_counted():
    enc = gcs()
    f = [enc.heartbeat() for _ in range(4)]
    ing = Ingress(accept=GCS_TYPES)
    feed_whole(ing, f[0] + _flip(f[1], 12) + f[2] + f[2] + f[3])
    assert (ing.stats.bad_crc, ing.stats.seq_gaps, ing.stats.duplicates) == (1, 1, 1)


def test_frames_of_other_types_from_the_sender_are_not_gaps():
    enc = gcs()
    cmd = enc.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    stream = enc.heartbeat() + enc.encode(cmd) + enc.heartbeat()
    ing = Ingress(accept=GCS_TYPES)
    assert len(feed_whole(ing, stream)) == 2
    assert ing.stats.seq_gaps == 0 and ing.stats.not_accepted_type == 1


# --- SYS_STATUS --------------------------------------------------------------------------------


def test_sys_status_errors_and_drop_rate_in_centi_percent():
    enc = gcs()
    ing = Ingress(accept=GCS_TYPES, sources=GCS)
    feed_whole(ing, enc.heartbeat() * 1 + b"junk" + enc.heartbeat() + _flip(enc.heartbeat(), 12)
               + enc.heartbeat())
    assert ing.stats.accepted == 3 and ing.stats.dropped() == 2
    errors, rate = ing.sys_status_comm()
    assert (errors, rate) == (2, 4000)  # 2 of 5, 40.00 %
    msg = enc.mav.sys_status_encode(0, 0, 0, 0, 0, -1, -1, rate, errors, 0, 0, 0, 0)
    (back,) = Decoder().feed(msg.pack(enc.mav))
    assert (back.errors_comm, back.drop_rate_comm) == (2, 4000)


def test_sys_status_saturates_at_uint16():
    ing = Ingress(datagrams=True)
    for _ in range(70_000):
        ing.stats.bad_crc += 1
    assert ing.sys_status_comm() == (65535, 10000)


def test_frames_lost_on_the_way_count_in_the_drop_rate_not_in_the_errors():
    enc = gcs()
    frames = [enc.heartbeat() for _ in range(10)]
    ing = Ingress(datagrams=True)
    for k, f in enumerate(frames):
        if k not in (3, 4, 7):  # lost on the way: the sender's sequence numbers say so
            ing.feed(f)
    assert ing.stats.seq_gaps == 3
    assert ing.stats.link_counts() == LinkCounts(received=7, dropped=0, lost=3)
    assert ing.sys_status_comm() == (0, 3000)  # 3 of the 10 sent; none arrived bad


def test_a_frame_that_arrives_corrupted_is_counted_once():
    enc = gcs()
    frames = [enc.heartbeat() for _ in range(10)]
    ing = Ingress(datagrams=True)
    for k, f in enumerate(frames):
        if k != 7:  # lost outright; frame 4 arrives with a bad CRC, which leaves a gap too
            ing.feed(_flip(f, 12) if k == 4 else f)
    st = ing.stats
    assert (st.bad_crc, st.seq_gaps) == (1, 2)
    assert st.link_counts() == LinkCounts(received=9, dropped=1, lost=1)
    assert ing.sys_status_comm() == (1, 2000)  # 2 of 10: one dropped, one lost


def test_garbage_and_refused_frames_count_over_what_was_sent():
    enc = gcs()
    ing = Ingress(accept=GCS_TYPES, datagrams=True)
    refused = enc.mav.set_actuator_control_target_encode(0, 0, 1, 1, [0.0] * 8)
    for f in (enc.heartbeat(), b"\x01 garbage", enc.heartbeat(), enc.encode(refused),
              enc.heartbeat(), enc.heartbeat()):
        ing.feed(f)
    assert ing.stats.link_counts() == LinkCounts(received=6, dropped=2, lost=0)
    assert ing.sys_status_comm() == (2, 3333)  # 2 of 6


def test_the_links_add_up():
    links = [LinkCounts(received=90, dropped=0, lost=10),
             LinkCounts(received=100, dropped=5, lost=0)]
    assert sys_status_comm(links) == (5, 750)  # 15 of the 200 sent
    assert sys_status_comm([]) == (0, 0)
    assert sys_status_comm([LinkCounts(70_000, 70_000, 0)]) == (65535, 10000)


# --- read boundaries ---------------------------------------------------------------------------


def _mixed_stream(seed: int) -> bytes:
    rng = random.Random(seed)
    parts = [c[1] for c in CASES]
    enc = gcs()
    out = []
    for _ in range(30):
        out.append(rng.choice([enc.heartbeat(), param_set(enc, rng.random())]))
        if rng.random() < 0.5:
            out.append(rng.choice(parts))
    return b"".join(out)


@settings(max_examples=60, deadline=None)
@given(seed=hs.integers(0, 10_000), cuts=hs.lists(hs.integers(0, 4000), max_size=40))
def test_read_boundaries_do_not_change_the_result(seed, cuts):
    data = _mixed_stream(seed)
    whole = Ingress(accept=GCS_TYPES, sources=GCS)
    expected = raw(feed_whole(whole, data))
    split = Ingress(accept=GCS_TYPES, sources=GCS)
    got = []
    last = 0
    for c in sorted({c % (len(data) + 1) for c in cuts}) + [len(data)]:
        got += split.feed(data[last:c])
        last = c
    got += split.end()
    assert raw(got) == expected
    assert split.stats == whole.stats
    check_books(split)


def test_one_byte_at_a_time_equals_one_read():
    data = _mixed_stream(7)
    a, b = Ingress(accept=GCS_TYPES, sources=GCS), Ingress(accept=GCS_TYPES, sources=GCS)
    assert raw(feed_bytewise(a, data)) == raw(feed_whole(b, data))
    assert a.stats == b.stats


# --- Decoder on the same scanner ---------------------------------------------------------------


def test_decoder_drops_unknown_ids_as_bad_frames():
    enc = Encoder()
    dec = Decoder()
    msgs = dec.feed(enc.heartbeat() + pack_frame(40_000, b"\x01", crc_extra=0) + enc.heartbeat())
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HEARTBEAT"]
    assert dec.stats.bad_frames == 1 and dec.stats.frames == 2


def test_decoder_feed_first_counts_a_cut_first_frame_and_keeps_nothing():
    enc = Encoder()
    dec = Decoder(track_seq=False)
    cut = enc.fin_command(1, [0.0], 0.17)[:20]
    assert dec.feed_first(cut) == []
    assert dec.stats.bad_frames == 1
    (msg,) = dec.feed_first(enc.fin_command(2, [0.0], 0.17))
    assert msg.time_usec == 2


@pytest.mark.parametrize("cut", [1, 6, 12])  # bytes of the 13-byte signature block left
def test_a_signed_frame_cut_in_its_signature_block_does_not_take_the_next_frame(cut):
    """The CRC does not cover the signature block, so the CRC alone would let a signed frame
    cut there borrow the next frame's first bytes as its signature."""
    key = bytes(range(32))
    signer = Encoder(system_id=255, component_id=190, signing_key=key)
    cut_frame = signer.heartbeat()[:-(13 - cut)]
    nxt = [signer.heartbeat(), gcs().heartbeat()]
    for ing in (Ingress(), Ingress(datagrams=True)):
        msgs = feed_whole(ing, cut_frame + b"".join(nxt))
        assert raw(msgs) == nxt
        assert nonzero_drops(ing.stats) == {"truncated": 1}
        check_books(ing)


# --- edges found by mutation testing (docs/testing.md, "Mutation testing") ---------------------


def test_a_bad_flag_byte_in_the_last_three_bytes_is_garbage_not_a_cut_frame():
    ing = Ingress(datagrams=True)
    assert ing.feed(b"\xfd\x05\x80") == []
    assert nonzero_drops(ing.stats) == {"garbage_runs": 1}
    assert ing.stats.garbage_bytes == 3 and ing.pending == 0
    check_books(ing)


def test_runs_duplicates_and_losses_keep_adding_up():
    enc = gcs()
    frames = [param_set(enc, float(k)) for k in range(6)]
    # garbage, a frame, garbage: two runs; frames 1 and 3 sent twice; 4 lost, then 2 more
    data = (b"\x00\x01" + frames[0] + b"\x02" + frames[1] + frames[1] + frames[2] + frames[3]
            + frames[3] + frames[5])
    for _ in range(3):
        enc.encode(enc.mav.heartbeat_encode(6, 8, 0, 0, 0))  # seq 6, 7, 8 never sent
    data += enc.encode(enc.mav.heartbeat_encode(6, 8, 0, 0, 0))
    ing = Ingress()
    feed_whole(ing, data)
    st = ing.stats
    assert st.garbage_runs == 2 and st.duplicates == 2
    assert st.seq_gaps == 1 + 3 and st.lost_by_source == {(255, 190): 4}
    assert st.as_dict()["lost_255_190"] == 4 and "lost_by_source" not in st.as_dict()


def test_bad_frames_count_the_undecodable_too():
    st = IngressStats(garbage_runs=1, truncated=2, bad_crc=3, unknown_msgid=4, undecodable=5)
    assert st.bad_frames() == 15


def test_sys_status_adds_the_drops_of_every_link():
    links = [LinkCounts(received=10, dropped=2, lost=0), LinkCounts(received=10, dropped=3,
                                                                    lost=0)]
    assert sys_status_comm(links) == (5, 2500)


def test_feed_first_counts_every_payloads_bytes():
    enc = gcs()
    dec = Decoder()
    a, b = param_set(enc), param_set(enc)
    dec.feed_first(a)
    dec.feed_first(b)
    assert dec.ingress.stats.bytes_in == len(a) + len(b)


def test_inbound_is_a_stream_unless_told_datagrams():
    from bridge.wire.ingress import Inbound

    frame = param_set(gcs())
    stream = Inbound(GCS_TYPES)
    assert stream.feed(frame[:7]) == [] and len(stream.feed(frame[7:])) == 1
    datagrams = Inbound(GCS_TYPES, datagrams=True)
    assert datagrams.feed(frame[:7]) == [] and datagrams.feed(frame[7:]) == []
    assert datagrams.counters["dropped_truncated"] == 1


def test_inbound_sources_pin_the_component_unless_it_is_zero():
    from bridge.wire.ingress import Inbound

    other = Encoder(system_id=255, component_id=191)
    pinned = Inbound(GCS_TYPES, sources=[(255, 190)])
    assert len(pinned.feed(param_set(gcs()))) == 1
    assert pinned.feed(param_set(other)) == [] and pinned.counters["dropped_wrong_source"] == 1
    anyone = Inbound(GCS_TYPES, sources=[(255, 0)])
    assert len(anyone.feed(param_set(other))) == 1


def test_a_cut_signed_frame_does_not_hold_back_the_frame_after_it():
    signer = Encoder(system_id=255, component_id=190, signing_key=bytes(range(32)))
    nxt = gcs().heartbeat()
    ing = Ingress()  # a stream: the good frame must come out of this very read
    assert raw(ing.feed(signer.heartbeat()[:-5] + nxt)) == [nxt]
    assert ing.pending == 0


def _tiny() -> bytes:
    """PARAM_REQUEST_LIST(0, 0): MAVLink 2 trims its zero payload to one byte, so its length
    byte reads as the "signed" flag to a scanner one byte early."""
    frame = gcs().encode(gcs().mav.param_request_list_encode(0, 0))
    assert frame[1] == 1
    return frame


@pytest.mark.parametrize("tail", [b"", bytes(300)])  # the false start incomplete, or complete
def test_a_valid_frame_one_byte_after_a_false_start_is_found(tail):
    frame = _tiny()
    ing = Ingress(datagrams=True)
    assert raw(ing.feed(b"\xfd" + frame + tail)) == [frame]
    assert ing.stats.truncated == 1
    check_books(ing)


def test_a_signed_frame_without_a_key_is_searched_only_in_its_signature_block():
    """A signed frame whose payload carries a whole frame is one frame: the CRC covers the
    payload, so only the signature block can hide the start of another."""
    inner = _tiny()
    signer = Encoder(system_id=255, component_id=190, signing_key=bytes(range(32)))
    outer = signer.encode(signer.mav.param_set_encode(1, 1, inner + b"xyz", 1.0,
                                                      mavlink2.MAV_PARAM_TYPE_REAL32))
    assert inner in outer
    ing = Ingress()
    assert raw(feed_whole(ing, outer)) == [outer]
    assert nonzero_drops(ing.stats) == {}


@pytest.mark.parametrize(("offset", "accepted"), [(0, True), (-1, False)])
def test_the_replay_window_is_inclusive_at_both_ends(offset, accepted):
    from bridge.wire.signing import Signing

    key, now, window = bytes(range(32)), 3_000_000_000_000, 1000
    for ts in (now - 6_000_000 + offset, now + window - offset):  # max_behind: one minute
        ing = Ingress(signing=Signing(key, clock=lambda: now, max_ahead=window))
        enc = Encoder(system_id=255, component_id=190, signing_key=key, clock=lambda t=ts: t)
        assert len(ing.feed(enc.heartbeat())) == int(accepted), ts
        assert ing.stats.replayed == int(not accepted)


def test_with_a_key_a_wrongly_signed_frame_is_searched_from_its_second_byte():
    """A frame that starts one byte into a frame signed with another key is found: with a key,
    a wrong signature makes the whole frame suspect, not only its signature block. Here the
    outer frame's length byte (253) is the inner frame's STX."""
    from bridge.wire.signing import Signing

    inner = pack_frame(0, b"\x07", seq=255, system_id=190, component_id=0x6E)  # HEARTBEAT
    payload = bytes([0, 0x07]) + inner[11:13] + bytes([0x11]) * 249
    outer = pack_frame(110, payload, system_id=255, component_id=190,
                       signing_key=bytes(32))  # FILE_TRANSFER_PROTOCOL, another key
    assert outer[1:14] == inner
    ing = Ingress(signing=Signing(bytes(range(32)), unsigned_types={"HEARTBEAT"}))
    assert raw(feed_whole(ing, outer)) == [inner]
    assert nonzero_drops(ing.stats) == {"truncated": 1, "garbage_runs": 1}
    check_books(ing)


def test_a_bad_frame_holding_the_start_of_an_incomplete_one_is_decided_with_its_datagram():
    bad = bytearray(param_set(gcs()))
    bad[-5:-2] = b"\xfd\xc8\x00"  # inside: an STX claiming 200 bytes the datagram has not
    assert bad.count(0xFD) == 2
    ing = Ingress(datagrams=True)
    assert ing.feed(bytes(bad)) == [] and ing.pending == 0
    assert nonzero_drops(ing.stats) == {"bad_crc": 1}
    good = param_set(gcs())
    assert raw(ing.feed(good)) == [good]
    check_books(ing)


def test_a_signed_frame_starting_in_a_bad_one_is_found_before_its_signature_is_all_there():
    """The start of a valid frame inside a bad one needs only the bytes its CRC covers: a
    datagram that ends in the found frame's signature block still cuts the bad frame there."""
    signer = Encoder(system_id=255, component_id=190, signing_key=bytes(range(32)))
    cut = signer.heartbeat()[:-5]  # 8 of the 13 bytes of the signature block
    hb = gcs().heartbeat()
    bad = _with_len(hb, len(hb) + len(cut) - 12)  # claims up to the datagram's end
    assert (bad + cut).count(0xFD) == 2
    ing = Ingress(datagrams=True)
    assert ing.feed(bad + cut) == []
    assert nonzero_drops(ing.stats) == {"truncated": 2}
    assert ing.stats.frame_bytes == len(bad + cut) and ing.pending == 0
    check_books(ing)


def test_a_frame_the_decoder_cannot_build_is_counted_undecodable_with_its_bytes(monkeypatch):
    """The dialect's decoder builds every frame the scanner passes (same ids, same CRC_EXTRA),
    so its refusal is stood in for: the frame is dropped and counted, the next one kept."""
    ing = Ingress()
    real = ing._mav.decode
    calls = []

    def refuse_first(buf):
        calls.append(bytes(buf))
        if len(calls) == 1:
            raise mavlink2.MAVError("cannot build it")
        return real(buf)

    monkeypatch.setattr(ing._mav, "decode", refuse_first)
    enc = gcs()
    first, second = param_set(enc, 1.0), param_set(enc, 2.0)
    assert raw(feed_whole(ing, first + second)) == [second]
    assert calls == [first, second]
    assert nonzero_drops(ing.stats) == {"undecodable": 1}
    assert ing.stats.frame_bytes == len(first + second)
    check_books(ing)
