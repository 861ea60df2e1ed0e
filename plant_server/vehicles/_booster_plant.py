"""The booster's simulation: ``StatePlant`` with its staging events, the gimbal limit of the
stage flying, and its ends (``staging``: first-stage separation; ``burnout``: the second
stage's)."""

from __future__ import annotations

import numpy as np

from bridge.wire.contract import PlantEvent
from plant_server.plant import Actuators, StatePlant
from plant_server.sensors import Channel, streams
from plant_server.vehicles import _booster_kernel as kn


class BoosterPlant(StatePlant):
    def __init__(self, sc, spec):
        limit, rate, tau = spec.actuator(sc)
        acts = Actuators([limit], [rate], [tau], sc.timing.physics_step_ns * 1e-9)
        period = 1.0 / sc.timing.imu_rate_hz
        rngs = streams(sc.sensors.seed, len(spec.sensor_names))
        sensors = {
            "pitch_rad": (Channel("pitch_rad", sc.sensors.pitch_rad, rngs[0], period),
                          lambda t, x, pos: x[4]),
            "pitch_rate_rad_s": (Channel("pitch_rate_rad_s", sc.sensors.pitch_rate_rad_s,
                                         rngs[1], period), lambda t, x, pos: x[5]),
        }
        params = spec.params(sc)
        super().__init__(sc, spec.f, params, spec.x0(sc), acts, spec.input_name, sensors,
                         spec.sample, spec.truth, spec.truth_fields, ends=_ended,
                         sample_fields=_clock_and_stage)
        self.packed = kn.pack(params)
        kn.plan(int(sc.timing.max_time_s * 1e9) // sc.timing.physics_step_ns)  # if it pays
        self._y = np.zeros(6)
        self._scratch = np.zeros((5, 6))
        s1, s2 = params["s1"], params["s2"]
        t1 = s1["burn_s"]
        t2 = t1 + params["coast_s"]
        # (time [s], kind, detail), in order
        self._schedule = [(t1, "burnout", "stage 1"), (t1, "staging", "stage 1 separated"),
                          (t2, "ignition", "stage 2"),
                          (t2 + s2["burn_s"], "burnout", "stage 2")]
        self._event_seq = 0
        self._stage_limits = (s1["limit"], s2["limit"])
        self._set_limit(1)

    def _set_limit(self, stage: int) -> None:
        lim = self._stage_limits[stage - 1]
        self.actuators.limits = (lim,)

    def stage(self) -> int:
        return kn.mass(self.t_s, self.packed.k)[kn.M_STAGE]

    def advance(self, commands, steps: int) -> None:
        """``StatePlant.advance`` with the kernel's RK4 step (``kn.rk4_step``)."""
        self.actuators.set(commands)
        step, y, t_ns, step_ns = self.actuators.step, self._y, self.t_ns, self.step_ns
        y[:] = self.x  # the state is ``x``, as for any StatePlant; ``y`` the kernel's copy
        for i in range(steps):
            kn.rk4_step(y, t_ns + i * step_ns, step_ns, step()[0], *self.packed, kn.LAYERS,
                        self._scratch)
        self.x = tuple(y.tolist())
        self.t_ns += steps * step_ns
        # the stage's gimbal limit holds through the step in which it changes
        self._set_limit(self.stage())

    def events(self) -> list[PlantEvent]:
        out = []
        while self._schedule and self._schedule[0][0] <= self.t_s + 1e-12:
            _, kind, detail = self._schedule.pop(0)
            out.append(PlantEvent(seq=self._event_seq, t_ns=self.t_ns, kind=kind,
                                  detail=detail))
            self._event_seq += 1
        return out


def _clock_and_stage(plant) -> dict[str, float]:
    return {"met_s": plant.t_s, "stage": float(plant.stage())}


def _ended(plant, until: str) -> str | None:
    p = plant.params
    t1 = p["s1"]["burn_s"]
    if until == "staging" and plant.t_s >= t1:
        return "staging"
    if plant.t_s >= t1 + p["coast_s"] + p["s2"]["burn_s"]:
        return "burnout"
    return None
