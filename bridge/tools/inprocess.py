"""The whole flight in one process: the same plant and flight-software cores, stepped
directly, with no Zenoh. For speed and for tests; in lockstep its fin commands equal the
three-process run's value for value, because both run the same code on the same numbers (the
IMU sample survives its JSON trip bit for bit, and the command is rounded to float32 in
``flightsw.core`` whichever way it then travels).

The log has the same contract channels as a three-process run. There is no MAVLink link here,
so there are no MAVLink channels; the commands are in ``arc/fsw/control``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from bridge.recorder import BULK_CHUNK_SIZE, Recorder
from bridge.wire import contract as c
from bridge.wire import scenario
from bridge.wire.scenario import Scenario
from flightsw.core import control_step, initial_state, law_options, make_config


def fly(sc: Scenario, mcap_path: Path, controller: str | None = None,
        metadata: dict[str, str] | None = None, anti_windup: str = "conditional",
        fin_deg: float | None = None, step_at_s: float | None = None) -> None:
    t = sc.timing
    plant = sc.vehicle_spec.plant(sc)
    until = scenario.until(sc)
    topics = c.topics(sc, controller)
    cfg = make_config(sc, controller, **law_options(anti_windup, fin_deg, step_at_s))
    state = initial_state(cfg)
    steps = t.imu_period_ns // t.physics_step_ns
    rec = Recorder(mcap_path, metadata=metadata, chunk_size=BULK_CHUNK_SIZE, topics=topics.json)
    write = rec.write_contract
    outputs = state.outputs
    reason = None
    try:
        rec.attach_scenario(sc)  # start-up, not flight: before the clock starts
    except BaseException:
        rec.close()
        raise
    t_wall = time.perf_counter()
    try:
        while True:
            for ev in plant.update_faults():
                write(c.KEY_FAULT, ev.t_ns, ev.encode())
            for ev in plant.events():
                write(c.KEY_PLANT_EVENT, ev.t_ns, ev.encode())
            sample = plant.sample()
            if sample is not None:
                write(topics.sample_key, sample.t_ns, sample.encode())
            truth = plant.truth()
            write(c.KEY_TRUTH, truth.t_ns, truth.encode())
            if plant.t_ns % cfg.control_period_ns == 0:  # sample or not, the loop runs
                state, outputs, info, _status = control_step(cfg, state, sample, plant.t_ns)
                write(c.KEY_FSW_CONTROL, info.t_ns, info.encode())
            plant.advance(outputs, steps)
            reason = plant.ended(until)
            if reason:
                truth = plant.truth()
                write(c.KEY_TRUTH, truth.t_ns, truth.encode())
                break
    except BaseException as exc:
        reason = f"error: {exc!r}"
        raise
    finally:
        rec.flush()  # the recording's cost belongs in the flight's wall time
        wall = time.perf_counter() - t_wall
        sim = plant.t_ns * 1e-9
        for node, steps_done in ((c.NODE_PLANT, plant.sample_seq), (c.NODE_FSW, state.steps)):
            rep = c.NodeReport(node=node, pid=os.getpid(), reason=reason or "error",
                               sim_time_s=sim, wall_time_s=wall, steps=steps_done,
                               stats=plant.stats() if node == c.NODE_PLANT else {},
                               counters={"invalid_samples": state.invalid_samples}
                               if node == c.NODE_FSW else {})
            key = c.KEY_PLANT_REPORT if node == c.NODE_PLANT else c.KEY_FSW_REPORT
            write(key, plant.t_ns, rep.encode())
        rec.close()
