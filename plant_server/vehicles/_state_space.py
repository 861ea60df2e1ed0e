"""The parts every state-space vehicle (the pendulums, later others) declares the same way:
its sensors as SI channels, the settling tolerances, and the
``VehicleSpec`` behaviour built on them (a ``StatePlant``, sensor and actuator faults, the
``states`` summary, a ``Model`` for design).

A vehicle module subclasses ``StateVehicleSpec`` and gives ``f`` (its equations), the names of
its states and input, its scenario sections and its messages. Sample fields named as states
measure those states (``measured``); the flight software's laws read them by name.
"""

from __future__ import annotations

import math
from dataclasses import fields

from bridge.wire import scenario as scn
from bridge.wire.scenario import check, whole
from bridge.wire.vehicle import Actuator, Model, VehicleSpec


def sensor_channels(sc) -> dict:
    """name -> ChannelConfig of the scenario's ``[sensors]`` (the seed left out)."""
    return {f.name: getattr(sc.sensors, f.name) for f in fields(sc.sensors) if f.name != "seed"}


class StateVehicleSpec(VehicleSpec):
    """A vehicle that is ``dx/dt = f(t, x, u, params)`` with SI sensor channels."""

    input_name: str = "u"  # the actuator's name (its fault target, its summary field)
    input_unit: str = ""
    until = ("max_time",)

    # --- what a vehicle module provides ---------------------------------------------------

    @staticmethod
    def f(t, x, u, p):
        raise NotImplementedError

    def params(self, sc) -> dict[str, float]:
        """The parameters of ``f`` for the scenario's plant (the true vehicle)."""
        raise NotImplementedError

    def design_params(self, sc) -> dict[str, float]:
        """The parameters the flight software designs with: the plant's, without the
        disturbances the flight adds (the design model knows the vehicle, not the weather)."""
        return self.params(sc)

    def x0(self, sc) -> tuple[float, ...]:
        raise NotImplementedError

    def truth_fields(self, plant) -> dict[str, float]:
        raise NotImplementedError

    # --- derived ----------------------------------------------------------------------------

    @property
    def fault_targets(self) -> dict[str, tuple[str, ...]]:
        out = {name: scn.SENSOR_FAULTS for name in self.sensor_names}
        out["sample"] = scn.SAMPLE_FAULTS
        out[self.input_name] = scn.ACTUATOR_FAULTS
        return out

    sensor_names: tuple[str, ...] = ()  # the fields of the sample (and of [sensors])

    def actuator(self, sc) -> tuple[float, float, float]:
        """(limit, rate limit [unit/s], time constant [s]) of the vehicle's one actuator, as
        its scenario section names them (units in the names)."""
        raise NotImplementedError

    def actuators(self, sc) -> tuple[Actuator, ...]:
        return (Actuator(self.input_name, self.input_unit, self.actuator(sc)[0]),)

    def operating_point(self, sc) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(x, u) the flight software linearises at: its reference, with no input."""
        ref = sc.reference
        return tuple(getattr(ref, name) for name in self.states), (0.0,)

    def model(self, sc) -> Model:
        x0, u0 = self.operating_point(sc)
        return Model(f=self.f, states=self.states, inputs=(self.input_name,),
                     params=self.design_params(sc), x0=x0, u0=u0)

    def plant(self, sc):
        from plant_server.plant import Actuators, StatePlant
        from plant_server.sensors import Channel, streams

        limit, rate, tau = self.actuator(sc)
        period = 1.0 / sc.timing.imu_rate_hz
        acts = Actuators([limit], [rate], [tau], sc.timing.physics_step_ns * 1e-9)
        rngs = streams(sc.sensors.seed, len(self.sensor_names))
        index = {name: i for i, name in enumerate(self.states)}
        sensors = {}
        for name, rng in zip(self.sensor_names, rngs, strict=True):
            i = index[name]
            sensors[name] = (Channel(name, getattr(sc.sensors, name), rng, period),
                             lambda t, x, pos, i=i: x[i])
        return StatePlant(sc, self.f, self.params(sc), self.x0(sc), acts, self.input_name,
                          sensors, self.sample, self.truth, self.truth_fields)

    def validate(self, sc) -> None:
        period = 1.0 / sc.timing.imu_rate_hz
        for name, ch in sensor_channels(sc).items():
            for f in ("noise_std", "resolution", "delay_s"):
                check(sc, getattr(ch, f) >= 0, f"[sensors.{name}] {f}", "must not be negative")
            check(sc, whole(ch.delay_s / period), f"[sensors.{name}] delay_s",
                  f"must be a whole number of sample periods ({period:g} s)")
        for f in fields(sc.settle):
            v = getattr(sc.settle, f.name)
            check(sc, v is None or v > 0, f"[settle] {f.name}", "must be positive")


def positive(sc, value: float, where: str) -> None:
    check(sc, math.isfinite(value) and value > 0, where, "must be positive")


def nonnegative(sc, value: float, where: str) -> None:
    check(sc, value >= 0, where, "must not be negative")
