"""What every vehicle's simulation provides, and the parts they share.

A plant owns simulated time, as ArduPilot's SITL vehicles do: ``advance(commands, steps)``
integrates a whole number of fixed steps with the actuator commands held, and nothing here
reads a clock. Pacing against the wall clock, and waiting for the flight software, are the
node's business (``plant_server.node``); the in-process run and the tools step a plant the same
way.

``Plant`` is the interface; ``StatePlant`` is a plant written as python-control would write
it, ``dx/dt = f(t, x, u, params)``, integrated with classical RK4 at the physics step, with its
actuators (``Actuators``: limit, rate limit, first-order lag, jam and slow faults) between the
commands and ``u`` and its sensors drawn from seeded noise streams.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence

from bridge.wire.contract import FaultEvent, PlantEvent
from plant_server.faults import FaultSchedule


class Plant(ABC):
    """One flight of one vehicle. Not thread-safe; one owner steps it."""

    t_ns: int = 0  # simulated time
    sample_seq: int = 0  # samples produced so far, lost ones included (the next one's seq)

    @abstractmethod
    def advance(self, commands: Sequence[float], steps: int) -> None:
        """Apply the actuator commands (one per ``VehicleSpec.actuators``) and integrate."""

    @abstractmethod
    def sample(self):
        """The sensor sample of now, as the sensors deliver it; None if it is lost (a drop
        fault). Its ``seq`` counts lost samples too, so the receiver sees the gap."""

    @abstractmethod
    def truth(self):
        """The true state of now (the vehicle's truth record)."""

    @abstractmethod
    def ended(self, until: str) -> str | None:
        """Why the flight is over (``until`` or ``max_time``), or None."""

    def update_faults(self) -> list[FaultEvent]:
        """Start and end the faults due by now; returns their events."""
        return []

    def events(self) -> list[PlantEvent]:
        """What the vehicle did since the last call (staging, ...); logged as PlantEvents."""
        return []

    def stats(self) -> dict[str, float]:
        """Figures for the plant's report (e.g. the apogee)."""
        return {}


class StatePlant(Plant):
    """A plant written as python-control would write it: ``dx/dt = f(t, x, u, params)`` with
    ``x`` and ``u`` tuples of floats, integrated with classical RK4 at the physics step with the
    actuators' positions held through each step (the actuators move between steps, as the
    rocket's servo does). Sensors are ``plant_server.sensors.Channel``s reading functions of
    the state; faults come from the scenario's ``[[faults]]``.

    A vehicle gives ``f``, its parameters, the initial state, the actuators, the sensors
    (sample field -> (channel, function of (t, x, positions) giving the true value)), the
    sample and truth message types and ``truth_fields`` (the truth record's fields besides
    ``seq`` and ``t_ns``). ``until``: the ends the vehicle has besides ``max_time``, as a
    function of the plant returning a reason or None."""

    def __init__(self, sc, f, params, x0, actuators: Actuators, actuator_target: str,
                 sensors: dict, sample_type, truth_type, truth_fields, ends=None,
                 sample_fields=None):
        self.sc, self.f, self.params = sc, f, params
        self.x = tuple(float(v) for v in x0)
        self.actuators, self.actuator_target = actuators, actuator_target
        self.sensors = sensors
        self.sample_type, self.truth_type = sample_type, truth_type
        self.truth_fields = truth_fields
        self.ends = ends
        self.sample_fields = sample_fields  # more fields of the sample, exact (a clock, a switch)
        self.step_ns = sc.timing.physics_step_ns
        self.t_ns = 0
        self.sample_seq = 0
        self.truth_seq = 0
        self.faults = FaultSchedule(sc.faults)

    @property
    def t_s(self) -> float:
        return self.t_ns * 1e-9

    def advance(self, commands: Sequence[float], steps: int) -> None:
        self.actuators.set(commands)
        f, p, dt = self.f, self.params, self.step_ns * 1e-9
        x = self.x
        step = self.actuators.step
        for i in range(steps):
            x = rk4(f, (self.t_ns + i * self.step_ns) * 1e-9, x, step(), p, dt)
        self.x = x
        self.t_ns += steps * self.step_ns

    def update_faults(self) -> list[FaultEvent]:
        events = self.faults.update(self.t_ns)
        if events:
            self.actuators.apply_faults(self.faults, self.actuator_target)
        return events

    def read_sensors(self, sensors: dict) -> dict[str, float]:
        """Each of ``sensors`` (name -> (channel, true value of (t, x, actuator position)))
        read now, through the active faults."""
        t, x, pos, faults = self.t_s, self.x, self.actuators.position, self.faults
        return {name: ch.read(true(t, x, pos), faults) for name, (ch, true) in sensors.items()}

    def sample(self):
        seq = self.sample_seq
        self.sample_seq += 1
        values = self.read_sensors(self.sensors)
        faults = self.faults
        if faults.active and faults.get("sample:drop"):
            return None
        if self.sample_fields is not None:
            values.update(self.sample_fields(self))
        return self.sample_type(seq=seq, t_ns=self.t_ns, **values)

    def truth(self):
        out = self.truth_type(seq=self.truth_seq, t_ns=self.t_ns, **self.truth_fields(self))
        self.truth_seq += 1
        return out

    def ended(self, until: str) -> str | None:
        if self.t_ns * 1e-9 >= self.sc.timing.max_time_s - 1e-12:
            return "max_time"
        return self.ends(self, until) if self.ends is not None else None


class Actuators:
    """The actuators between the flight software's commands and the dynamics: per channel a
    travel limit, a rate limit and a first-order lag, advanced once per physics step; and the
    jam (hold position) and slow (rate limit times a factor) faults. Plain floats: a vehicle
    has a handful of actuators, and the step runs once per physics step."""

    def __init__(self, limits: Sequence[float], rate_limits: Sequence[float],
                 time_constants: Sequence[float], step_s: float):
        self.limits = tuple(float(v) for v in limits)
        self.rates = tuple(float(v) for v in rate_limits)  # 0: none
        self.alpha = tuple(1.0 - math.exp(-step_s / tau) if tau > 0 else 1.0
                           for tau in time_constants)
        self.step_s = step_s
        self.position = (0.0,) * len(self.limits)
        self.command = (0.0,) * len(self.limits)
        self.jammed = False
        self.slow = 1.0

    def set(self, commands: Sequence[float]) -> None:
        """Take the flight software's commands, limited to the travel (a non-finite command
        is taken as neutral: it never reaches the vehicle)."""
        if len(commands) != len(self.limits):
            raise ValueError(f"expected {len(self.limits)} commands, got {len(commands)}")
        self.command = tuple(min(max(c, -lim), lim) if math.isfinite(c) else 0.0
                             for c, lim in zip(commands, self.limits, strict=True))

    def step(self) -> tuple[float, ...]:
        """Move one physics step toward the command; the new positions."""
        if self.jammed:
            return self.position
        out = []
        for pos, cmd, alpha, rate in zip(self.position, self.command, self.alpha, self.rates,
                                         strict=True):
            move = (cmd - pos) * alpha
            if self.slow != 1.0:  # an actuator with no rate limit slows from 1000 units/s
                rate = (rate or 1000.0) * self.slow
            if rate > 0.0:
                lim = rate * self.step_s
                move = min(max(move, -lim), lim)
            out.append(pos + move)
        self.position = tuple(out)
        return self.position

    def apply_faults(self, faults: FaultSchedule, target: str) -> None:
        self.jammed = faults.get(f"{target}:jam") is not None
        slow = faults.get(f"{target}:slow")
        self.slow = slow.value if slow is not None else 1.0


def rk4(f, t: float, x: tuple, u: tuple, params, dt: float) -> tuple:
    """One classical Runge-Kutta step of ``dx/dt = f(t, x, u, params)``, ``u`` held; tuples
    of floats in and out (for a handful of states plain floats are faster than arrays)."""
    h = 0.5 * dt
    k1 = f(t, x, u, params)
    k2 = f(t + h, tuple(a + h * b for a, b in zip(x, k1, strict=True)), u, params)
    k3 = f(t + h, tuple(a + h * b for a, b in zip(x, k2, strict=True)), u, params)
    k4 = f(t + dt, tuple(a + dt * b for a, b in zip(x, k3, strict=True)), u, params)
    s = dt / 6.0
    return tuple(a + s * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                 for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True))
