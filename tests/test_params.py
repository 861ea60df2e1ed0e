"""The parameter protocol's edges: gains set on a gain-scheduled preset, the refusal texts a
ground station shows, the slew limit's floor, a parameter list streamed a few values per step,
a flood of ground-station frames held to a fixed number per step; flightsw's command line; the
serial flight computer's start-up and sample timing. Frames are real pymavlink frames; no
Zenoh."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest

from bridge.wire import contract as c
from bridge.wire.contract import float32
from bridge.wire.ingress import GCS_COMMANDS, Decoder, Inbound
from bridge.wire.mavlink import Encoder
from bridge.wire.scenario import load
from flightsw.core import control_step, make_config
from flightsw.laws.pid import retune
from flightsw.laws.roll import LoopState
from flightsw.params import (
    GCS_FRAMES_PER_STEP,
    PARAM_VALUES_PER_STEP,
    CommandQueue,
    ParamServer,
    apply,
    table,
)
from plant_server.vehicles.rocket import ImuSample

from sitl_helpers import ROOT

SCHEDULED = "pi-vanguard-scheduled"


def _one(frame: bytes):
    (msg,) = Decoder().feed(frame)
    return msg


def _server(sc) -> ParamServer:
    return ParamServer(make_config(sc), Encoder())


@pytest.fixture(scope="module")
def vanguard():
    return load("vanguard")


@pytest.fixture(scope="module")
def ksp():
    return load("ksp")


def _fly(cfg, state, steps: int, qbar_pa: float = 5000.0, start: int = 0):
    """``steps`` control steps at a dynamic pressure between two schedule points, with a
    roll rate that changes (so a derivative term has something to act on)."""
    infos = []
    for k in range(start, start + steps):
        sample = ImuSample(seq=k, t_ns=k * cfg.control_period_ns,
                             gyro=(20.0 + 5.0 * math.sin(0.3 * k), 0.0, 0.0),
                             accel=(0.0, 0.0, 0.0), baro_alt_m=0.0, diff_pressure_pa=qbar_pa)
        state, _fin, info, _ = control_step(cfg, state, sample)
        infos.append(info)
    return state, infos


# --- a gain-scheduled preset --------------------------------------------------------------------

def test_kd_set_on_a_scheduled_preset_is_the_gain_the_loop_flies(vanguard):
    cfg = make_config(vanguard, SCHEDULED)
    state, _ = _fly(cfg, LoopState(), 30)
    assert state.gains is not None and state.gains.kd == 0.0
    srv, gcs = _server(vanguard), Encoder(255, 190)
    msg = _one(gcs.encode(gcs.mav.param_set_encode(1, 1, b"RR_KD", 0.05, 9)))
    cfg2, state2, frames, (ch,) = srv.handle(msg, cfg, state, 0)
    kd = float32(0.05)  # as PARAM_SET carried it
    assert ch.accepted
    assert state2.gains.kd == kd  # the gains the next step uses, not only cfg's
    # bumpless, from the gains in force (the schedule's Kp and Ki at this qbar)
    assert state2.pid == retune(state.gains, state.gains._replace(kd=kd), cfg.limits,
                                state.pid)
    _, infos = _fly(cfg2, state2, 5, start=30)
    _, unchanged = _fly(cfg, state, 5, start=30)
    assert all(i.d != 0.0 for i in infos[1:]) and all(i.d == 0.0 for i in unchanged)
    assert _one(frames).param_value == pytest.approx(0.05)


def test_tf_set_on_a_scheduled_preset_takes_effect(vanguard):
    cfg = make_config(vanguard, SCHEDULED)
    state, _ = _fly(cfg, LoopState(), 30)
    cfg, state = apply(cfg, state, "RR_KD", 0.05)
    cfg, state = apply(cfg, state, "RR_TF", 0.2)
    assert (state.gains.kd, state.gains.tf) == (0.05, 0.2)
    state, _ = _fly(cfg, state, 3, start=30)
    assert (state.gains.kd, state.gains.tf) == (0.05, 0.2)  # the schedule keeps them


def test_param_value_of_a_scheduled_gain_is_the_gain_in_force(vanguard):
    cfg = make_config(vanguard, SCHEDULED)
    state, _ = _fly(cfg, LoopState(), 10)
    assert state.gains.kp != cfg.gains.kp  # 5000 Pa is well past the first point
    srv, gcs = _server(vanguard), Encoder(255, 190)
    for name, in_force in ((b"RR_KP", state.gains.kp), (b"RR_KI", state.gains.ki)):
        msg = _one(gcs.encode(gcs.mav.param_request_read_encode(1, 1, name, -1)))
        answer = _one(srv.handle(msg, cfg, state, 0)[2])
        assert answer.param_value == float32(in_force)
    # and a refused Kp set answers with it too, and records it as the old value
    msg = _one(gcs.encode(gcs.mav.param_set_encode(1, 1, b"RR_KP", 2.0, 9)))
    cfg2, _, frames, (ch,) = srv.handle(msg, cfg, state, 0)
    assert cfg2 == cfg and not ch.accepted and ch.old == state.gains.kp
    values = [m for m in Decoder().feed(frames) if m.get_type() == "PARAM_VALUE"]
    assert values[0].param_value == float32(state.gains.kp)


def test_before_the_first_step_a_scheduled_preset_reads_its_configured_gains(vanguard):
    cfg = make_config(vanguard, SCHEDULED)
    values = {p.name: p.get(cfg, LoopState()) for p in table(cfg)}
    assert values["RR_KP"] == cfg.gains.kp and values["RR_KI"] == cfg.gains.ki


# --- refusals -----------------------------------------------------------------------------------

def _refusals(sc, cfg):
    """A refused set of every parameter, each way it can be refused."""
    for p in table(cfg):
        for value in (p.lo - 1.5, p.hi + 1.0, -123456789.0, 1e30, math.nan, math.inf):
            yield p, value
        if p.integer:
            yield p, p.lo + 0.5


@pytest.mark.parametrize("preset", [None, SCHEDULED, "pid-ksp-thesis"])
def test_every_refusal_text_fits_a_statustext_whole_with_the_true_bounds(preset):
    sc = load("ksp" if preset == "pid-ksp-thesis" else "vanguard")
    cfg, state = make_config(sc, preset), LoopState()
    srv, gcs = _server(sc), Encoder(255, 190)
    seen = 0
    for p, value in _refusals(sc, cfg):
        msg = _one(gcs.encode(gcs.mav.param_set_encode(1, 1, p.name.encode(), value, 9)))
        _, _, frames, (ch,) = srv.handle(msg, cfg, state, 0)
        assert not ch.accepted, (p.name, value)
        (text,) = [m.text for m in Decoder().feed(frames) if m.get_type() == "STATUSTEXT"]
        raw = text.encode()
        assert len(raw) <= 50 and not raw.endswith(b"\x00"), text
        assert text.startswith(f"PARAM_SET refused {p.name}")
        if math.isfinite(value) and not p.lo <= value <= p.hi:
            assert f"{p.lo:g}..{p.hi:g}" in text, text  # the whole range, not cut
            assert f"{p.lo:g}..{p.hi:g}" in ch.reason
        assert ch.reason  # the full reason is kept
        seen += 1
    assert seen >= 6 * len(srv.params)


def test_the_texts_that_were_cut_now_read_whole(vanguard):
    srv, gcs = _server(vanguard), Encoder(255, 190)
    cfg = make_config(vanguard)
    for name, value, text in (
            (b"RR_OUT_LIM_DEG", 0.0, "PARAM_SET refused RR_OUT_LIM_DEG 0 not in 0.1..10"),
            (b"RR_SLEW_DEG_S", -1.0, "PARAM_SET refused RR_SLEW_DEG_S: 0 or 1..100000"),
            (b"RR_KP", -1.0, "PARAM_SET refused RR_KP -1 not in 0..1000")):
        msg = _one(gcs.encode(gcs.mav.param_set_encode(1, 1, name, value, 9)))
        _, _, frames, (ch,) = srv.handle(msg, cfg, LoopState(), 0)
        texts = [m.text for m in Decoder().feed(frames) if m.get_type() == "STATUSTEXT"]
        assert texts == [text]


def test_refusals_for_other_reasons_fit_too(vanguard, ksp):
    gcs = Encoder(255, 190)
    cases = ((vanguard, SCHEDULED, b"RR_KP", 1.0, "PARAM_SET refused RR_KP: set by the schedule"),
             (ksp, "pid-ksp-thesis", b"RR_TF", 0.0, "PARAM_SET refused RR_TF: must be > 0"),
             (ksp, None, b"RR_STALE_PER", 2.5, "PARAM_SET refused RR_STALE_PER 2.5: not whole"),
             (ksp, None, b"RR_KP", math.nan, "PARAM_SET refused RR_KP nan: not finite"),
             (ksp, None, b"RR_NOPE" + b"\xff" * 9, 1.0, "unknown parameter RR_NOPE"))
    for sc, preset, name, value, text in cases:
        msg = _one(gcs.encode(gcs.mav.param_set_encode(1, 1, name, value, 9)))
        _, _, frames, _ = _server(sc).handle(msg, make_config(sc, preset), LoopState(), 0)
        (got,) = [m.text for m in Decoder().feed(frames) if m.get_type() == "STATUSTEXT"]
        assert got.startswith(text) and len(got.encode()) <= 50, got


# --- the slew limit's floor -----------------------------------------------------------------------

@pytest.mark.parametrize("value,ok", [(0.0, True), (1e-6, False), (0.5, False), (1.0, True),
                                      (250.0, True), (100_000.0, True), (100_001.0, False)])
def test_the_slew_limit_is_off_or_at_least_one_degree_per_second(ksp, value, ok):
    srv, gcs = _server(ksp), Encoder(255, 190)
    cfg = make_config(ksp)
    msg = _one(gcs.encode(gcs.mav.param_set_encode(1, 1, b"RR_SLEW_DEG_S", value, 9)))
    cfg2, _, _, (ch,) = srv.handle(msg, cfg, LoopState(), 0)
    assert ch.accepted == ok, ch.reason
    assert cfg2.output_rate_rad_s == (math.radians(value) if ok else cfg.output_rate_rad_s)


# --- the parameter list, streamed -----------------------------------------------------------------

def _list_frame(gcs) -> bytes:
    return gcs.encode(gcs.mav.param_request_list_encode(1, 1))


def test_a_parameter_list_is_streamed_a_few_values_per_step(ksp):
    srv, gcs = _server(ksp), Encoder(255, 190)
    cfg, state = make_config(ksp), LoopState()
    assert srv.handle(_one(_list_frame(gcs)), cfg, state, 0)[2] == b""
    per_step = []
    while frames := srv.stream(cfg, state):
        per_step.append(Decoder().feed(frames))
    n = len(srv.params)
    assert len(per_step) == math.ceil(n / PARAM_VALUES_PER_STEP)
    assert all(len(step) <= PARAM_VALUES_PER_STEP for step in per_step)
    values = [m for step in per_step for m in step]
    assert [m.param_index for m in values] == list(range(n))
    assert all(m.param_count == n for m in values)
    assert [m.param_id for m in values] == [p.name for p in srv.params]


def test_a_new_list_while_one_streams_restarts_it(ksp):
    srv, gcs = _server(ksp), Encoder(255, 190)
    cfg, state = make_config(ksp), LoopState()
    srv.handle(_one(_list_frame(gcs)), cfg, state, 0)
    first = Decoder().feed(srv.stream(cfg, state))
    for _ in range(100):  # a flood of requests is one list, not a hundred
        srv.handle(_one(_list_frame(gcs)), cfg, state, 0)
    rest = []
    while frames := srv.stream(cfg, state):
        rest += Decoder().feed(frames)
    assert [m.param_index for m in first] == list(range(PARAM_VALUES_PER_STEP))
    assert [m.param_index for m in rest] == list(range(len(srv.params)))
    assert srv.counters["param_requests"] == 101


def test_a_streamed_value_is_the_one_in_force_when_it_goes_out(ksp):
    srv, gcs = _server(ksp), Encoder(255, 190)
    cfg, state = make_config(ksp), LoopState()
    srv.handle(_one(_list_frame(gcs)), cfg, state, 0)
    srv.stream(cfg, state)
    cfg, state = apply(cfg, state, "RR_STALE_PER", 7.0)  # index 7: not yet sent
    values = []
    while frames := srv.stream(cfg, state):
        values += Decoder().feed(frames)
    assert {m.param_id: m.param_value for m in values}["RR_STALE_PER"] == 7.0


# --- a flood from the ground station --------------------------------------------------------------

def _queue(sc, capacity: int = 64) -> CommandQueue:
    return CommandQueue(_server(sc), Inbound(GCS_COMMANDS), capacity=capacity)


def test_a_flood_cannot_make_one_step_handle_more_than_the_cap(ksp):
    q, gcs = _queue(ksp), Encoder(255, 190)
    cfg, state = make_config(ksp), LoopState()
    # 200 datagrams of 100 requests each, the measured flood, all arrived before one step
    for _ in range(200):
        q.put(b"".join(_list_frame(gcs) for _ in range(100)))
    assert q.pending == 64 and q.counters["gcs_frames_pending_max"] == 64
    assert q.counters["dropped_gcs_overflow"] == 200 * 100 - 64
    steps = 0
    while q.pending:
        handled = q.server.counters["param_requests"]
        cfg, state, frames, changes = q.step(cfg, state, 0)
        assert q.server.counters["param_requests"] - handled <= GCS_FRAMES_PER_STEP
        assert len(Decoder().feed(frames)) <= PARAM_VALUES_PER_STEP
        steps += 1
    assert steps == 64 // GCS_FRAMES_PER_STEP
    assert q.counters["gcs_frames_handled"] == 64


def test_queued_sets_are_applied_in_order_a_few_per_step(ksp):
    q, gcs = _queue(ksp), Encoder(255, 190)
    cfg, state = make_config(ksp), LoopState(steps=10)
    q.put(b"".join(gcs.encode(gcs.mav.param_set_encode(1, 1, b"RR_KI", 0.1 * k, 9))
                   for k in range(1, 11)))
    applied = []
    while q.pending:
        cfg, state, _, changes = q.step(cfg, state, state.steps * 10_000_000)
        assert len(changes) <= GCS_FRAMES_PER_STEP
        applied += [(ch.step, ch.new) for ch in changes]
        state = state._replace(steps=state.steps + 1)  # a control step in between
    assert [v for _, v in applied] == pytest.approx([0.1 * k for k in range(1, 11)])
    # each change is recorded at the step it was taken, which is what replay applies it at
    assert [s for s, _ in applied] == [10] * 4 + [11] * 4 + [12] * 2
    assert cfg.gains.ki == pytest.approx(1.0)


def test_a_set_is_answered_right_away_even_while_a_list_streams(ksp):
    q, gcs = _queue(ksp), Encoder(255, 190)
    cfg, state = make_config(ksp), LoopState()
    q.put(_list_frame(gcs) + gcs.encode(gcs.mav.param_set_encode(1, 1, b"RR_KP", 2.0, 9)))
    cfg, state, frames, (ch,) = q.step(cfg, state, 0)
    msgs = Decoder().feed(frames)
    assert ch.accepted and cfg.gains.kp == 2.0
    assert "RR_KP" in [m.param_id for m in msgs]
    assert len(msgs) <= PARAM_VALUES_PER_STEP + 1


class _Inbox:
    def __init__(self):
        self.items = []

    def try_recv(self):
        return self.items.pop(0) if self.items else None


class _Sample:
    def __init__(self, payload: bytes):
        self.payload = type("P", (), {"to_bytes": lambda _self: payload})()
        self.attachment = type("A", (), {"to_bytes": lambda _self: c.stamp(0, 0)})()


class _Node:
    """What ``FlightSoftware`` asks of a Zenoh node, and no Zenoh."""

    def __init__(self):
        self.inboxes: dict[str, _Inbox] = {}
        self.session = type("S", (), {"declare_subscriber": lambda *_a, **_k: None})()
        self.published: dict[str, list[bytes]] = {}

    def inbox(self, key, capacity=4096):
        return self.inboxes.setdefault(key, _Inbox())

    def publisher(self, key, never_block=False):
        out = self.published.setdefault(key, [])
        return type("Pub", (), {"put": lambda _self, data, attachment=None: out.append(data)})()

    def on_peer_lost(self, _callback):
        pass


def test_a_flooded_flight_software_handles_the_cap_per_step_and_empties_its_inbox(ksp):
    from flightsw.node import FlightSoftware

    node = _Node()
    fsw = FlightSoftware(node, ksp, None, "conditional")
    gcs = Encoder(255, 190)
    inbox = node.inboxes[c.KEY_GCS_MAVLINK]
    inbox.items = [_Sample(b"".join(_list_frame(gcs) for _ in range(100)))
                   for _ in range(200)]
    inbox.items.append(_Sample(gcs.encode(gcs.mav.param_set_encode(1, 1, b"RR_KP", 2.0, 9))))
    out = fsw.ground_station(0)
    assert not inbox.items  # nothing backs up into the subscriber
    assert fsw.params.counters["param_requests"] == GCS_FRAMES_PER_STEP
    assert len(Decoder().feed(out)) == PARAM_VALUES_PER_STEP
    assert fsw.gcs.counters["dropped_gcs_overflow"] == 200 * 100 + 1 - 64
    for _ in range(40):
        fsw.ground_station(0)
    assert fsw.params.counters["param_requests"] == 64 and fsw.cfg.gains.kp == 1.11


# --- flightsw's command line ----------------------------------------------------------------------

def test_a_signing_key_without_serial_is_an_argument_error(tmp_path):
    key = tmp_path / "key"
    key.write_text("00" * 32)
    r = subprocess.run([sys.executable, "-m", "flightsw.node", "--signing-key", str(key),
                        "--startup-timeout", "1"],
                       capture_output=True, text=True, cwd=ROOT, timeout=60,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 2
    assert "--signing-key goes with --serial" in r.stderr


# --- the serial flight computer -------------------------------------------------------------------

@pytest.mark.parametrize("imu_hz", [100, 1000, 640])
def test_hil_sample_time_rebuilds_seq_and_time_from_microseconds(imu_hz):
    from flightsw.serial_link import sample_time

    period_ns = 1_000_000_000 // imu_hz
    for seq in list(range(2000)) + [10**7 + 1, 10**8 + 3]:
        t_ns = seq * period_ns
        assert sample_time(t_ns // 1000, period_ns) == (seq, t_ns), seq


def test_at_640_hz_every_control_sample_runs_the_loop(tmp_path):
    """At 640 Hz a sample every 1562.5 us: the microseconds HIL_SENSOR carries do not divide
    by the period, and the loop must still run at every control period."""
    from flightsw.core import is_control_sample
    from flightsw.serial_link import sample_time

    period_ns = 1_000_000_000 // 640
    control_ns = 1_000_000_000 // 160
    cfg = make_config(load("vanguard"))._replace(control_period_ns=control_ns)
    control = [s for s in range(640)
               if is_control_sample(cfg, ImuSample(
                   seq=s, t_ns=sample_time(s * period_ns // 1000, period_ns)[1],
                   gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, 0.0), baro_alt_m=0.0))]
    assert control == list(range(0, 640, 4))


def test_the_serial_flight_computer_flies_none_of_an_earlier_sessions_bytes(vanguard):
    pytest.importorskip("serial")
    from flightsw.serial_link import SerialFlightComputer

    master, slave = os.openpty()
    try:
        import tty

        tty.setraw(slave)
        name = os.ttyname(slave)
        enc = Encoder()
        stale = b"".join(enc.hil_sensor(k * 10_000, (0.0, 0.0, -9.8), (1.0, 0.0, 0.0),
                                        1013.25, 0.0, 15.0) for k in range(20))
        os.write(master, stale)  # left in the line by an earlier session
        fc = SerialFlightComputer(name, 230400, vanguard, None, "conditional", None, 2.0, 30.0)
        try:
            assert fc.port.in_waiting == 0
            assert fc.counters["samples"] == 0
        finally:
            fc.close()
    finally:
        os.close(master)
        os.close(slave)


def test_the_serial_port_is_emptied_right_after_it_is_opened(vanguard, monkeypatch):
    """Not left to the platform: pyserial's POSIX open happens to flush, others need not."""
    serial = pytest.importorskip("serial")
    from flightsw.serial_link import SerialFlightComputer

    calls = []

    class Port:
        def __init__(self, *args, **kwargs):
            calls.append("open")

        def reset_input_buffer(self):
            calls.append("reset_input_buffer")

    monkeypatch.setattr(serial, "Serial", Port)
    SerialFlightComputer("/dev/null", 230400, vanguard, None, "conditional", None, 2.0, 30.0)
    assert calls == ["open", "reset_input_buffer"]



def test_the_serial_flight_computer_answers_commands_and_ftp_on_its_line(vanguard):
    """In HIL the flight computer answers what a ground station sends down the line, as the
    Zenoh flight software does (flightsw.gcs_services)."""
    pytest.importorskip("serial")
    import select

    from flightsw.serial_link import SerialFlightComputer

    master, slave = os.openpty()
    try:
        import tty

        tty.setraw(slave)
        tty.setraw(master)
        fc = SerialFlightComputer(os.ttyname(slave), 230400, vanguard, None, "conditional",
                                  None, 2.0, 30.0)
        try:
            gcs = Encoder(255, 230)
            request = gcs.encode(gcs.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0,
                                                             0))
            ftp = gcs.encode(gcs.mav.file_transfer_protocol_encode(
                0, 1, 1, [5, 0, 9, 4, 1, 0, 0, 0, 0, 0, 0, 0, 0x40] + [0] * 238))
            for msg in Inbound(GCS_COMMANDS).feed(request + ftp):
                fc.on_message(msg[0])
            fc.port.flush()
            got, dec = [], Decoder()
            while len(got) < 3 and select.select([master], [], [], 5.0)[0]:
                got += dec.feed(os.read(master, 4096))
        finally:
            fc.close()
    finally:
        os.close(master)
        os.close(slave)
    assert [m.get_type() for m in got] == ["COMMAND_ACK", "AUTOPILOT_VERSION",
                                           "FILE_TRANSFER_PROTOCOL"]
    assert got[0].result == 0 and got[2].payload[:6] == [6, 0, 9, 129, 1, 4]
    assert fc.report("done")["counters"]["ftp_naks"] == 1
