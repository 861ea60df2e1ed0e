"""Unit tests of the MAVLink edge's pure logic: the inbound filter, telemetry thinning and
renumbering, the parameter table and server, the HIL sensor conversion. Frames are real
pymavlink frames; nothing here opens a socket."""

from __future__ import annotations

import math

import pytest

from bridge.gcs import Decimator, resequence
from bridge.wire.hil_protocol import HilError, line_load, parse_device
from bridge.wire.ingress import GCS_COMMANDS, Decoder, Inbound
from bridge.wire.mavlink import Encoder, split_frames
from bridge.wire.scenario import load
from flightsw.core import control_step, make_config
from flightsw.laws.pid import pid_step
from flightsw.laws.roll import LoopState
from flightsw.params import ParamServer, apply, table
from plant_server.vehicles.rocket import ImuSample, hil_to_imu, imu_to_hil

# --- inbound --------------------------------------------------------------------------------

def test_inbound_keeps_accepted_types_and_counts_the_rest():
    gcs = Encoder(255, 190)
    good = gcs.encode(gcs.mav.param_request_list_encode(1, 1))
    other = gcs.encode(gcs.mav.system_time_encode(0, 0))
    bad = bytearray(gcs.encode(gcs.mav.param_request_list_encode(1, 1)))
    bad[-1] ^= 0xFF  # CRC
    last = gcs.encode(gcs.mav.param_request_list_encode(1, 1))
    inbound = Inbound(GCS_COMMANDS, datagrams=True)
    got = inbound.feed(b"\x00garbage" + good + other + bytes(bad) + last)
    assert [m.get_type() for m, _ in got] == ["PARAM_REQUEST_LIST"] * 2
    assert got[0][1] == good  # the raw frame, to forward unchanged
    k = inbound.counters
    assert k["accepted"] == 2 and k["dropped_not_accepted_type"] == 1
    assert k["dropped_garbage_runs"] == 1 and k["dropped_bad_crc"] == 1
    assert inbound.dropped == 3 and inbound.bad_frames == 2
    # 3 of 5; the bad frame's hole in the sender's numbers is not a second loss
    assert inbound.drop_rate_centipercent() == 6000


def test_with_a_key_only_signed_frames_get_through():
    key = bytes(range(32))
    plain = Encoder(255, 190)
    signed = Encoder(255, 190, signing_key=key)
    wrong = Encoder(255, 190, signing_key=bytes(32 * [7]))
    inbound = Inbound(GCS_COMMANDS, signing_key=key, datagrams=True)
    for frame in (plain.encode(plain.mav.param_request_list_encode(1, 1)),
                  wrong.encode(wrong.mav.param_request_list_encode(1, 1)),
                  signed.encode(signed.mav.param_request_list_encode(1, 1))):
        inbound.feed(frame)
    k = inbound.counters
    assert (k["accepted"], k["dropped_unsigned"], k["dropped_bad_signature"]) == (1, 1, 1)


def test_inbound_rejects_senders_it_does_not_know():
    fc, stranger = Encoder(1, 1), Encoder(7, 1)
    hb = [m.encode(m.mav.heartbeat_encode(9, 0, 0, 0, 4)) for m in (fc, stranger)]
    inbound = Inbound({"HEARTBEAT"}, sources=[(1, 1)])
    assert len(inbound.feed(b"".join(hb))) == 1
    assert inbound.counters["dropped_wrong_source"] == 1


# --- thinning and renumbering -------------------------------------------------------------------

def test_split_frames_finds_every_frame_by_its_header():
    e = Encoder()
    payload = e.fin_command(0, [0.1, 0.1], 0.17) + e.heartbeat() + e.statustext("x")
    ids = [i for i, _ in split_frames(payload)]
    assert ids == [375, 36, 0, 253]
    assert b"".join(f for _, f in split_frames(payload)) == payload
    assert split_frames(b"\x01\x02")[0][0] == -1


def test_decimator_keeps_ground_station_rates_and_a_gap_free_sequence():
    e, d, dec = Encoder(), Decimator(), Decoder()
    out = b""
    for k in range(500):  # 5 s of a 100 Hz loop
        t = k * 10_000_000
        payload = e.fin_command(t // 1000, [0.1, 0.1], 0.17)
        if k % 4 == 0:
            payload += e.attitude(t // 1_000_000, 0.0, 0.0)
        if k % 100 == 0:
            payload += e.heartbeat()
        if k == 250:
            payload += e.statustext("FAILSAFE test")
        out += d.select(payload, t)
    msgs = dec.feed(out)
    counts: dict[str, int] = {}
    for m in msgs:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert counts == {"ACTUATOR_OUTPUT_STATUS": 50, "SERVO_OUTPUT_RAW": 50, "ATTITUDE": 125,
                      "HEARTBEAT": 5, "STATUSTEXT": 1}
    assert dec.stats.bad_frames == 0 and dec.stats.seq_gaps == 0


def test_resequence_recomputes_the_crc_and_leaves_signed_frames_alone():
    e = Encoder()
    frame = e.heartbeat()
    again = resequence(frame, 200)
    (m,) = Decoder(track_seq=False).feed(again)
    assert m.get_seq() == 200 and m.get_type() == "HEARTBEAT"
    key = bytes(range(32))
    signed = Encoder(signing_key=key).heartbeat()
    assert resequence(signed, 5) == signed  # no key: the signature would no longer hold


def test_with_a_key_forwarded_frames_are_renumbered_and_signed():
    key = bytes(range(32))
    d = Decimator(signing_key=key)
    other = Encoder(signing_key=bytes(32 * [9]))  # signed with a key we do not hold: replaced
    out = d.select(Encoder().heartbeat() + other.statustext("x"), 0)
    inbound = Inbound({"HEARTBEAT", "STATUSTEXT"}, signing_key=key, datagrams=True)
    got = inbound.feed(out)
    assert [m.get_type() for m, _ in got] == ["HEARTBEAT", "STATUSTEXT"]
    assert [m.get_seq() for m, _ in got] == [0, 1]  # one sender (1/1), numbered on
    assert inbound.dropped == 0


# --- parameters --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ksp():
    return load("ksp")


def test_parameter_names_fit_mavlink_and_read_the_configuration(ksp):
    cfg = make_config(ksp)
    params = table(cfg)
    assert all(len(p.name) <= 16 for p in params)
    values = {p.name: p.get(cfg, LoopState()) for p in params}
    assert values["RR_KP"] == 1.11 and values["RR_KI"] == 0.666
    assert values["RR_OUT_LIM_DEG"] == pytest.approx(10.0)
    assert values["RR_STALE_PER"] == ksp.controller.stale_periods


def test_every_writable_parameter_round_trips_through_apply(ksp):
    cfg, state = make_config(ksp), LoopState()
    for p in table(cfg):
        value = p.lo + (p.hi - p.lo) / 4
        value = float(round(value)) if p.integer else value
        new_cfg, new_state = apply(cfg, state, p.name, value)
        assert p.get(new_cfg, new_state) == pytest.approx(value, rel=1e-12), p.name


def test_a_gain_change_through_apply_is_bumpless(ksp):
    cfg = make_config(ksp)
    state = LoopState()
    for k in range(50):
        sample = ImuSample(seq=k, t_ns=k * 10_000_000, gyro=(0.05, 0.0, 0.0),
                             accel=(0.0, 0.0, 0.0), baro_alt_m=0.0)
        state, (fin, *_), info, _ = control_step(cfg, state, sample)
    new_cfg, new_state = apply(cfg, state, "RR_KP", 3.0)
    # the same error once more: exactly the output the old gains give
    _, kept = pid_step(new_cfg.gains, new_cfg.limits, new_state.pid, 0.0, 0.05, 0.01)
    _, old = pid_step(cfg.gains, cfg.limits, state.pid, 0.0, 0.05, 0.01)
    assert kept.output == pytest.approx(old.output, abs=1e-12)
    _, naive = pid_step(new_cfg.gains, cfg.limits, state.pid, 0.0, 0.05, 0.01)
    assert abs(naive.output - old.output) > 0.05  # what a plain switch would have done


def _server(sc):
    return ParamServer(make_config(sc), Encoder())


def test_param_set_is_applied_answered_and_recorded(ksp):
    srv, gcs = _server(ksp), Encoder(255, 190)
    cfg, state = make_config(ksp), LoopState(steps=42)
    (msg,) = Decoder().feed(gcs.encode(gcs.mav.param_set_encode(1, 1, b"RR_KI", 0.5, 9)))
    cfg2, _, frames, (ch,) = srv.handle(msg, cfg, state, 420_000_000)
    assert cfg2.gains.ki == 0.5
    (answer,) = Decoder().feed(frames)
    assert answer.param_id == "RR_KI" and answer.param_value == 0.5
    assert answer.param_index == 1 and answer.param_count == len(srv.params)
    assert (ch.name, ch.old, ch.new, ch.accepted, ch.step, ch.t_ns) == \
        ("RR_KI", 0.666, 0.5, True, 42, 420_000_000)
    assert ch.source == "mavlink 255/190"


@pytest.mark.parametrize("name,value,why", [
    (b"RR_KP", -1.0, "0..1000"), (b"RR_KP", math.nan, "not finite"),
    (b"RR_STALE_PER", 2.5, "whole"), (b"RR_OUT_LIM_DEG", 45.0, "0.1..10"),
    (b"RR_NOPE", 1.0, "unknown parameter"),
])
def test_a_refused_set_answers_with_the_value_in_force(ksp, name, value, why):
    srv, gcs = _server(ksp), Encoder(255, 190)
    cfg = make_config(ksp)
    (msg,) = Decoder().feed(gcs.encode(gcs.mav.param_set_encode(1, 1, name, value, 9)))
    cfg2, _, frames, (ch,) = srv.handle(msg, cfg, LoopState(), 0)
    assert cfg2 == cfg and not ch.accepted and why in ch.reason
    answers = Decoder().feed(frames)
    texts = [m.text for m in answers if m.get_type() == "STATUSTEXT"]
    assert texts and why in texts[0]
    values = [m for m in answers if m.get_type() == "PARAM_VALUE"]
    if why != "unknown parameter":
        p = srv.params[srv.index[ch.name]]
        assert values[0].param_value == pytest.approx(p.get(cfg, LoopState()))
    else:
        assert not values


def test_requests_for_another_vehicle_are_ignored(ksp):
    srv, gcs = _server(ksp), Encoder(255, 190)
    (msg,) = Decoder().feed(gcs.encode(gcs.mav.param_request_list_encode(2, 1)))
    assert srv.handle(msg, make_config(ksp), LoopState(), 0)[2] == b""
    assert srv.counters["param_not_for_us"] == 1
    (msg,) = Decoder().feed(gcs.encode(gcs.mav.param_request_read_encode(1, 1, b"", 4)))
    (m,) = Decoder().feed(srv.handle(msg, make_config(ksp), LoopState(), 0)[2])
    assert m.param_id == "RR_REF_RAD_S" and m.param_index == 4


# --- HIL sensor conversion ------------------------------------------------------------------------

def test_hil_sensor_is_body_si_and_converts_back_to_the_sensors_own_units():
    sc = load("vanguard")  # gyro in deg/s, accelerometer in g
    sample = ImuSample(seq=7, t_ns=70_000_000, gyro=(57.29577951308232, 0.0, -5.0),
                         accel=(1.0, 0.0, 0.0), baro_alt_m=100.0)
    accel, gyro, p_hpa, alt, temp, dp = imu_to_hil(sample, sc.sensors)
    assert gyro[0] == pytest.approx(1.0) and gyro[2] == pytest.approx(-math.radians(5.0))
    assert accel[0] == pytest.approx(9.80665)
    assert p_hpa == pytest.approx(1001.3, abs=0.2) and alt == 100.0
    assert temp == pytest.approx(14.35, abs=0.01)
    assert dp == 0.0
    frame = Encoder().hil_sensor(70_000, accel, gyro, p_hpa, alt, temp, 123.5)
    (msg,) = Decoder().feed(frame)
    back = hil_to_imu(msg, sc.sensors, 7)
    assert back.t_ns == sample.t_ns and back.seq == 7
    for a, b in zip(back.gyro, sample.gyro, strict=True):
        assert a == pytest.approx(b, rel=1e-6, abs=1e-6)  # float32 on the wire
    assert back.accel[0] == pytest.approx(1.0, rel=1e-6)
    assert back.diff_pressure_pa == pytest.approx(12350.0, rel=1e-6)


def test_a_remapped_gyro_survives_the_trip():
    from dataclasses import replace

    sc = load("ksp")
    gyro = replace(sc.sensors.gyro, axes=["-z", "+x", "+y"])
    sensors = replace(sc.sensors, gyro=gyro)
    sample = ImuSample(seq=0, t_ns=0, gyro=(0.1, 0.2, 0.3), accel=(0.0, 0.0, -9.8),
                         baro_alt_m=0.0)
    _, body, *_ = imu_to_hil(sample, sensors)
    assert body == pytest.approx((0.2, 0.3, -0.1))  # sensor x reads -body z, ...
    (msg,) = Decoder().feed(Encoder().hil_sensor(0, (0, 0, -9.8), body, 1013.25, 0.0, 15.0))
    assert hil_to_imu(msg, sensors, 0).gyro == pytest.approx((0.1, 0.2, 0.3), rel=1e-6)


def test_device_specs_and_the_line_budget():
    assert parse_device("/dev/ttyUSB0") == ("/dev/ttyUSB0", 230400)
    assert parse_device("/dev/ttyUSB0:921600") == ("/dev/ttyUSB0", 921600)
    with pytest.raises(HilError, match="whole number"):
        parse_device("/dev/ttyUSB0:fast")
    down, up = line_load(100, 100, 230400)
    assert down == pytest.approx(0.32, abs=0.01) and up == pytest.approx(0.23, abs=0.01)
    assert line_load(1000, 1000, 230400)[0] > 1.0  # 1 kHz needs a faster line


def test_scheduled_gains_are_not_set_by_hand():
    sc = load("vanguard")
    cfg = make_config(sc, "pi-vanguard-scheduled")
    srv, gcs = _server(sc), Encoder(255, 190)
    (msg,) = Decoder().feed(gcs.encode(gcs.mav.param_set_encode(1, 1, b"RR_KP", 2.0, 9)))
    cfg2, _, _, (ch,) = srv.handle(msg, cfg, LoopState(), 0)
    assert cfg2 == cfg and not ch.accepted and "schedule" in ch.reason
