"""The whole flight in one process: the same plant and flight-software cores, stepped
directly, with no Zenoh. For speed and for tests; in lockstep its commands equal the
three-process run's value for value, because both run the same code on the same numbers (the
sample survives its JSON trip bit for bit, and the command is rounded to float32 in
``flightsw.core`` whichever way it then travels).

The log has the channels of a three-process run's: the contract's, and the flight software's
MAVLink frames (``arc/fsw/mavlink``, made by ``flightsw.outbound`` as the flight software
makes them, byte for byte the same) with their decoded copies (``mavlink/<MESSAGE>``); only
the bridge's own (its report, its ground-station link) are missing, as there is no bridge.
``fly`` also returns the flight's messages as objects, so its summary needs no read-back of
the log; ``fly_in_memory`` flies the same loop and keeps only those.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from pathlib import Path

from bridge.recorder import BULK_CHUNK_SIZE, MAVLINK_ENCODING, Recorder
from bridge.tools.summary import FlightLog
from bridge.wire import contract as c
from bridge.wire import scenario
from bridge.wire.ingress import Decoder
from bridge.wire.mavlink import Encoder, split_frames, type_name
from bridge.wire.scenario import Scenario
from flightsw.core import control_step, initial_state, law_options, make_config
from flightsw.outbound import HeartbeatClock, Outbound


def fly(sc: Scenario, mcap_path: Path, controller: str | None = None,
        metadata: dict[str, str] | None = None, anti_windup: str = "conditional",
        fin_deg: float | None = None, step_at_s: float | None = None) -> FlightLog:
    """Fly ``sc`` and record it to ``mcap_path``; the flight's messages, as the log has them,
    for its summary."""
    plant, cfg = _prepare(sc, controller, anti_windup, fin_deg, step_at_s)
    rec = Recorder(mcap_path, metadata=metadata, chunk_size=BULK_CHUNK_SIZE,
                   topics=c.topics(sc, controller).json)
    messages: dict[str, list] = defaultdict(list)
    frames: list[tuple[int, bytes]] = []
    try:
        rec.attach_scenario(sc)  # start-up, not flight: before the clock starts
        write, write_raw = rec.write_contract, rec.write

        def emit(key, t_ns, msg):
            write(key, t_ns, msg.encode())
            messages[key].append(msg)

        def emit_frames(t_ns, data):
            write_raw(c.KEY_FSW_MAVLINK, t_ns, data, MAVLINK_ENCODING)
            frames.append((t_ns, data))

        # the recording's cost belongs in the flight's wall time: flushed before it stops
        _loop(sc, plant, cfg, emit, emit_frames, rec.flush)
        # the decoded copies, as the bridge adds them when its log closes
        decoder = Decoder(track_seq=False)
        for t_ns, data in frames:
            rec.write_frames_decoded(t_ns, data, decoder)
    finally:
        rec.close()
    return FlightLog.in_memory(sc, metadata or {}, messages, counts=rec.counts)


def fly_in_memory(sc: Scenario, controller: str | None = None,
                  metadata: dict[str, str] | None = None, anti_windup: str = "conditional",
                  fin_deg: float | None = None, step_at_s: float | None = None) -> FlightLog:
    """Fly ``sc`` and keep what it would record as objects, not a log: a flight whose
    figures are all that is wanted (a campaign's) skips encoding, writing and reading back,
    which cost about half as much again as the flight. ``summarize`` takes the result."""
    plant, cfg = _prepare(sc, controller, anti_windup, fin_deg, step_at_s)
    messages: dict[str, list] = defaultdict(list)
    decoded: dict[str, int] = defaultdict(int)  # the log's decoded copies, counted by type

    def emit_frames(t_ns, data):
        messages[c.KEY_FSW_MAVLINK].append(data)
        for msgid, _frame in split_frames(data):
            decoded[f"{c.MAVLINK_DECODED_PREFIX}/{type_name(msgid)}"] += 1

    _loop(sc, plant, cfg, lambda key, t_ns, msg: messages[key].append(msg), emit_frames,
          lambda: None)
    counts = {k: len(v) for k, v in messages.items() if v}
    return FlightLog.in_memory(sc, metadata or {}, messages, counts=dict(counts, **decoded))


def _prepare(sc: Scenario, controller, anti_windup, fin_deg, step_at_s):
    """The plant and the flight software's configuration; a bad choice raises here, before
    anything is written."""
    cfg = make_config(sc, controller, **law_options(anti_windup, fin_deg, step_at_s))
    return sc.vehicle_spec.plant(sc), cfg


def _loop(sc: Scenario, plant, cfg, emit, emit_frames, flush) -> None:
    """The flight, each message handed to ``emit(key, t_ns, message)`` and each step's MAVLink
    frames to ``emit_frames(t_ns, bytes)``; ``flush`` runs before the wall clock stops."""
    t = sc.timing
    until = scenario.until(sc)
    topics = c.topics(sc)
    state = initial_state(cfg)
    out = Outbound(sc, cfg, Encoder())
    heartbeat = HeartbeatClock()
    steps = t.imu_period_ns // t.physics_step_ns
    outputs = state.outputs
    reason = None
    t_wall = time.perf_counter()
    try:
        while True:
            for ev in plant.update_faults():
                emit(c.KEY_FAULT, ev.t_ns, ev)
            for ev in plant.events():
                emit(c.KEY_PLANT_EVENT, ev.t_ns, ev)
            sample = plant.sample()
            if sample is not None:
                emit(topics.sample_key, sample.t_ns, sample)
            truth = plant.truth()
            emit(c.KEY_TRUTH, truth.t_ns, truth)
            t_ns = plant.t_ns
            if t_ns % cfg.control_period_ns == 0:  # sample or not, the loop runs
                if sample is None:  # lost to a fault: the flight software's timer still fires
                    emit(c.KEY_TICK, t_ns, c.ClockTick(seq=plant.sample_seq - 1, t_ns=t_ns))
                state, outputs, info, status = control_step(cfg, state, sample, t_ns)
                emit_frames(t_ns, out.command(t_ns, outputs) + out.rest(
                    cfg, state, info, status, heartbeat.due(t_ns)))
                emit(c.KEY_FSW_CONTROL, info.t_ns, info)
            plant.advance(outputs, steps)
            reason = plant.ended(until)
            if reason:
                truth = plant.truth()
                emit(c.KEY_TRUTH, truth.t_ns, truth)
                break
    except BaseException as exc:
        reason = f"error: {exc!r}"
        raise
    finally:
        flush()
        wall = time.perf_counter() - t_wall
        sim = plant.t_ns * 1e-9
        for node, steps_done in ((c.NODE_PLANT, plant.sample_seq), (c.NODE_FSW, state.steps)):
            rep = c.NodeReport(node=node, pid=os.getpid(), reason=reason or "error",
                               sim_time_s=sim, wall_time_s=wall, steps=steps_done,
                               stats=plant.stats() if node == c.NODE_PLANT else {},
                               counters={"invalid_samples": state.invalid_samples}
                               if node == c.NODE_FSW else {})
            key = c.KEY_PLANT_REPORT if node == c.NODE_PLANT else c.KEY_FSW_REPORT
            emit(key, plant.t_ns, rep)
