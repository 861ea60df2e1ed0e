"""The simple inverted pendulum of seed 000 (SPEC section 7): a launch vehicle's gimbal
attitude control as a point mass on a massless rod with a torque at its base.

Equation of motion, theta = 0 upright (the document's eq. 2.11 measures theta from hanging
down; the sign of the gravity term turns over with it)::

    m L^2 theta'' = m g L sin(theta) - c theta' + tau + tau_d(t)

``tau`` is the motor's torque (``[motor]``: limit, rate limit, lag), ``c`` a viscous
friction at the pivot (the document's is none), ``tau_d`` the disturbance: a torque pulse
(``[disturbance]``), as the document's disturbance-rejection runs. Linearised at upright this
is the document's eq. 2.14, ``A = [[0, 1], [g/L, 0]]``, ``B = [0, 1/(m L^2)]``.

Sensors: an angle encoder on the pivot (``theta_rad``) and a rate gyro on the rod
(``omega_rad_s``), each with noise, bias, quantisation and delay (``[sensors.*]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

from bridge.wire.contract import Message, doc
from bridge.wire.scenario import Scenario
from plant_server.sensors import ChannelConfig
from plant_server.vehicles._state_space import (
    StateVehicleSpec,
    nonnegative,
    positive,
)


@dataclass(frozen=True)
class PendulumBody:
    """``[pendulum]``."""

    mass_kg: float  # the point mass m
    length_m: float  # the rod L
    gravity_m_s2: float = 9.81
    friction_n_m_s: float = 0.0  # viscous friction at the pivot, c


@dataclass(frozen=True)
class PendulumState:
    """``[initial]`` and ``[reference]``: a state of the pendulum."""

    theta_rad: float = 0.0
    omega_rad_s: float = 0.0


@dataclass(frozen=True)
class Motor:
    """``[motor]``: the torque motor at the pivot."""

    torque_limit_n_m: float  # the most torque it gives
    rate_limit_n_m_s: float = 0.0  # how fast its torque can change; 0: no limit
    time_constant_s: float = 0.0  # first-order lag of its torque loop; 0: none


@dataclass(frozen=True)
class Disturbance:
    """``[disturbance]``: a torque pulse at the pivot."""

    torque_n_m: float = 0.0
    start_s: float = 0.0
    duration_s: float = 0.0


@dataclass(frozen=True)
class PendulumSensors:
    seed: int = 1
    theta_rad: ChannelConfig = ChannelConfig()  # the angle encoder
    omega_rad_s: ChannelConfig = ChannelConfig()  # the rate gyro


@dataclass(frozen=True)
class PendulumSettle:
    """``[settle]``: the band around the reference each state must stay in to count as
    settled (``summary.json`` ``settling_time_s``); a state left out is not checked."""

    theta_rad: float | None = None
    omega_rad_s: float | None = None


@dataclass(frozen=True, kw_only=True)
class PendulumScenario(Scenario):
    pendulum: PendulumBody
    motor: Motor
    initial: PendulumState = PendulumState()
    reference: PendulumState = PendulumState()
    disturbance: Disturbance = Disturbance()
    sensors: PendulumSensors = PendulumSensors()
    settle: PendulumSettle = PendulumSettle()


class PendulumSample(Message, frozen=True):
    """The encoder's angle and the gyro's rate, in SI units."""

    seq: Annotated[int, doc("sample counter, +1 per sample")]
    t_ns: Annotated[int, doc("simulated time of the sample [ns]")]
    theta_rad: Annotated[float, doc("pivot encoder: angle from upright [rad]")]
    omega_rad_s: Annotated[float, doc("rate gyro on the rod [rad/s]")]


class PendulumTruth(Message, frozen=True):
    seq: int
    t_ns: Annotated[int, doc("simulated time [ns]")]
    theta_rad: Annotated[float, doc("angle from upright [rad]")]
    omega_rad_s: Annotated[float, doc("angular rate [rad/s]")]
    torque_cmd_n_m: Annotated[float, doc("motor torque commanded [N m]")]
    torque_n_m: Annotated[float, doc("motor torque applied [N m]")]
    disturbance_n_m: Annotated[float, doc("disturbance torque [N m]")]


def disturbance(t: float, p: dict) -> float:
    return p["d_torque"] if p["d_start"] <= t < p["d_end"] else 0.0


def dynamics(t: float, x: tuple, u: tuple, p: dict) -> tuple[float, float]:
    theta, omega = x
    inertia = p["m"] * p["L"] * p["L"]
    moment = p["m"] * p["g"] * p["L"] * math.sin(theta) - p["c"] * omega + u[0] \
        + disturbance(t, p)
    return omega, moment / inertia


class PendulumSpec(StateVehicleSpec):
    kind = "pendulum"
    description = "inverted pendulum with a torque at its base (seed 000 ch. 2)"
    scenario = PendulumScenario
    sample_name = "sample"
    sample = PendulumSample
    truth = PendulumTruth
    default_law = "lqr"
    states = ("theta_rad", "omega_rad_s")
    sensor_names = ("theta_rad", "omega_rad_s")
    input_name = "torque"
    input_unit = "N m"
    f = staticmethod(dynamics)

    def actuator(self, sc) -> tuple[float, float, float]:
        a = sc.motor
        return a.torque_limit_n_m, a.rate_limit_n_m_s, a.time_constant_s

    def params(self, sc: PendulumScenario) -> dict[str, float]:
        b, d = sc.pendulum, sc.disturbance
        return {"m": b.mass_kg, "L": b.length_m, "g": b.gravity_m_s2, "c": b.friction_n_m_s,
                "d_torque": d.torque_n_m, "d_start": d.start_s,
                "d_end": d.start_s + d.duration_s}

    def design_params(self, sc) -> dict[str, float]:
        return dict(self.params(sc), d_torque=0.0)

    def x0(self, sc: PendulumScenario) -> tuple[float, float]:
        return sc.initial.theta_rad, sc.initial.omega_rad_s

    def truth_fields(self, plant) -> dict[str, float]:
        theta, omega = plant.x
        return {"theta_rad": theta, "omega_rad_s": omega,
                "torque_cmd_n_m": float(plant.actuators.command[0]),
                "torque_n_m": float(plant.actuators.position[0]),
                "disturbance_n_m": disturbance(plant.t_s, plant.params)}

    def paper_model(self, sc: PendulumScenario):
        """The document's printed linear model (eq. 2.14, Appendix A)."""
        b = sc.pendulum
        g, L, m = b.gravity_m_s2, b.length_m, b.mass_kg
        return [[0.0, 1.0], [g / L, 0.0]], [[0.0], [1.0 / (m * L * L)]]

    def validate(self, sc: PendulumScenario) -> None:
        super().validate(sc)
        a = sc.motor
        positive(sc, a.torque_limit_n_m, "[motor] torque_limit_n_m")
        nonnegative(sc, a.rate_limit_n_m_s, "[motor] rate_limit_n_m_s")
        nonnegative(sc, a.time_constant_s, "[motor] time_constant_s")
        b = sc.pendulum
        positive(sc, b.mass_kg, "[pendulum] mass_kg")
        positive(sc, b.length_m, "[pendulum] length_m")
        positive(sc, b.gravity_m_s2, "[pendulum] gravity_m_s2")
        nonnegative(sc, b.friction_n_m_s, "[pendulum] friction_n_m_s")
        d = sc.disturbance
        nonnegative(sc, d.start_s, "[disturbance] start_s")
        nonnegative(sc, d.duration_s, "[disturbance] duration_s")


VEHICLE = PendulumSpec()
