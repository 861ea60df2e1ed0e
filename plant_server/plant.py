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

import numpy as np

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


class Actuators:
    """The actuators between the flight software's commands and the dynamics: per channel a
    travel limit, a rate limit and a first-order lag, advanced once per physics step; and the
    jam (hold position) and slow (rate limit times a factor) faults."""

    def __init__(self, limits: Sequence[float], rate_limits: Sequence[float],
                 time_constants: Sequence[float], step_s: float):
        self.limits = np.asarray(limits, dtype=float)
        self.rates = np.asarray(rate_limits, dtype=float)  # 0: none
        self.alpha = np.array([1.0 - math.exp(-step_s / tau) if tau > 0 else 1.0
                               for tau in time_constants])
        self.step_s = step_s
        self.position = np.zeros(len(self.limits))
        self.command = np.zeros(len(self.limits))
        self.jammed = False
        self.slow = 1.0

    def set(self, commands: Sequence[float]) -> None:
        """Take the flight software's commands (limited to the travel)."""
        c = np.asarray(commands, dtype=float)
        if c.shape != self.limits.shape:
            raise ValueError(f"expected {len(self.limits)} commands, got {len(c)}")
        self.command = np.clip(np.nan_to_num(c, nan=0.0), -self.limits, self.limits)

    def step(self) -> np.ndarray:
        """Move one physics step toward the command; the new positions."""
        if self.jammed:
            return self.position
        move = (self.command - self.position) * self.alpha
        rates = self.rates
        if self.slow != 1.0:  # an actuator with no rate limit slows from 1000 units/s
            rates = np.where(rates > 0, rates, 1000.0) * self.slow
        if np.any(rates > 0):
            lim = np.where(rates > 0, rates * self.step_s, np.inf)
            move = np.clip(move, -lim, lim)
        self.position = self.position + move
        return self.position

    def apply_faults(self, faults: FaultSchedule, target: str) -> None:
        self.jammed = faults.get(f"{target}:jam") is not None
        slow = faults.get(f"{target}:slow")
        self.slow = slow.value if slow is not None else 1.0


def rk4(f, t: float, x: np.ndarray, u: np.ndarray, params, dt: float) -> np.ndarray:
    """One classical Runge-Kutta step of ``dx/dt = f(t, x, u, params)``, ``u`` held."""
    k1 = f(t, x, u, params)
    k2 = f(t + 0.5 * dt, x + 0.5 * dt * k1, u, params)
    k3 = f(t + 0.5 * dt, x + 0.5 * dt * k2, u, params)
    k4 = f(t + dt, x + dt * k3, u, params)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
