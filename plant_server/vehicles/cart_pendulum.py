"""The inverted pendulum on a cart of seed 000 (SPEC section 7): thrust vectoring moving the
base of a launch vehicle, as a force on a cart carrying a point mass on a rod.

State ``[x, v, theta, omega]``, theta = 0 upright. The equations are the document's appendix
(``pendoncart``), with ``D = m L^2 (M + m (1 - cos^2 theta))``::

    x''     = ( -m^2 L^2 g cos(theta) sin(theta) + m L^2 (m L omega^2 sin(theta) - d v) ) / D
              + m L^2 (u + F_d(t)) / D
    theta'' = ( (m + M) m g L sin(theta) - m L cos(theta) (m L omega^2 sin(theta) - d v) ) / D
              - m L cos(theta) (u + F_d(t)) / D

``u`` is the drive's force (``[drive]``: limit, rate limit, lag), ``F_d`` a disturbance force pulse
(``[disturbance]``, none by default). Linearised at upright this gives
``(m + M) g / (M L)`` and ``-1 / (M L)`` in the last row; the document's printed model
(eq. 3.38) has ``m L`` there, a slip (SPEC section 7) that ``paper_model`` keeps for comparison.

Sensors, each a channel with noise, bias, quantisation and delay: the cart's position
encoder ``x_m`` and speed ``v_m_s``, the rod's angle encoder ``theta_rad`` and rate gyro
``omega_rad_s``. A controller may use all of them (LQR) or only some (the LQG flight reads
``x_m`` alone and estimates the rest).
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
class CartBody:
    """``[cart]``."""

    cart_mass_kg: float  # M
    pendulum_mass_kg: float  # m, the point mass on the rod
    length_m: float  # L
    gravity_m_s2: float = 9.81
    damping_n_s_m: float = 0.0  # d, the cart's viscous friction


@dataclass(frozen=True)
class CartState:
    """``[initial]`` and ``[reference]``: a state of the cart and pendulum."""

    x_m: float = 0.0
    v_m_s: float = 0.0
    theta_rad: float = 0.0
    omega_rad_s: float = 0.0


@dataclass(frozen=True)
class Drive:
    """``[drive]``: what pushes the cart (the gimbal's role)."""

    force_limit_n: float  # the most force it gives
    rate_limit_n_s: float = 0.0  # how fast its force can change; 0: no limit
    time_constant_s: float = 0.0  # first-order lag of its force; 0: none


@dataclass(frozen=True)
class Disturbance:
    """``[disturbance]``: a force pulse on the cart."""

    force_n: float = 0.0
    start_s: float = 0.0
    duration_s: float = 0.0


@dataclass(frozen=True)
class CartSensors:
    seed: int = 1
    x_m: ChannelConfig = ChannelConfig()  # the cart's position encoder
    v_m_s: ChannelConfig = ChannelConfig()  # its wheel speed
    theta_rad: ChannelConfig = ChannelConfig()  # the rod's angle encoder
    omega_rad_s: ChannelConfig = ChannelConfig()  # the rod's rate gyro


@dataclass(frozen=True)
class CartSettle:
    """``[settle]``: the band around the reference each state must stay in to count as
    settled; a state left out is not checked."""

    x_m: float | None = None
    v_m_s: float | None = None
    theta_rad: float | None = None
    omega_rad_s: float | None = None


@dataclass(frozen=True, kw_only=True)
class CartScenario(Scenario):
    cart: CartBody
    drive: Drive
    initial: CartState = CartState()
    reference: CartState = CartState()
    disturbance: Disturbance = Disturbance()
    sensors: CartSensors = CartSensors()
    settle: CartSettle = CartSettle()


class CartSample(Message, frozen=True):
    """What the cart's and the rod's sensors read, in SI units."""

    seq: Annotated[int, doc("sample counter, +1 per sample")]
    t_ns: Annotated[int, doc("simulated time of the sample [ns]")]
    x_m: Annotated[float, doc("cart position encoder [m]")]
    v_m_s: Annotated[float, doc("cart wheel speed [m/s]")]
    theta_rad: Annotated[float, doc("rod angle encoder, from upright [rad]")]
    omega_rad_s: Annotated[float, doc("rod rate gyro [rad/s]")]


class CartTruth(Message, frozen=True):
    seq: int
    t_ns: Annotated[int, doc("simulated time [ns]")]
    x_m: Annotated[float, doc("cart position [m]")]
    v_m_s: Annotated[float, doc("cart speed [m/s]")]
    theta_rad: Annotated[float, doc("rod angle from upright [rad]")]
    omega_rad_s: Annotated[float, doc("rod angular rate [rad/s]")]
    force_cmd_n: Annotated[float, doc("drive force commanded [N]")]
    force_n: Annotated[float, doc("drive force applied [N]")]
    disturbance_n: Annotated[float, doc("disturbance force [N]")]


def disturbance(t: float, p: dict) -> float:
    return p["d_force"] if p["d_start"] <= t < p["d_end"] else 0.0


def dynamics(t: float, x: tuple, u: tuple, p: dict) -> tuple[float, float, float, float]:
    """``pendoncart`` of the document's appendix."""
    _, v, theta, omega = x
    m, M, L, g, d = p["m"], p["M"], p["L"], p["g"], p["d"]
    force = u[0] + disturbance(t, p)
    s, c = math.sin(theta), math.cos(theta)
    D = m * L * L * (M + m * (1.0 - c * c))
    common = m * L * omega * omega * s - d * v
    xdd = (-m * m * L * L * g * c * s + m * L * L * common) / D + m * L * L * force / D
    thdd = ((m + M) * m * g * L * s - m * L * c * common) / D - m * L * c * force / D
    return v, xdd, omega, thdd


class CartPendulumSpec(StateVehicleSpec):
    kind = "cart-pendulum"
    description = "inverted pendulum on a cart, a force on the cart (seed 000 ch. 3)"
    scenario = CartScenario
    sample_name = "sample"
    sample = CartSample
    truth = CartTruth
    default_law = "lqr"
    states = ("x_m", "v_m_s", "theta_rad", "omega_rad_s")
    sensor_names = ("x_m", "v_m_s", "theta_rad", "omega_rad_s")
    input_name = "drive"
    input_unit = "N"
    f = staticmethod(dynamics)

    def actuator(self, sc) -> tuple[float, float, float]:
        a = sc.drive
        return a.force_limit_n, a.rate_limit_n_s, a.time_constant_s

    def params(self, sc: CartScenario) -> dict[str, float]:
        b, dist = sc.cart, sc.disturbance
        return {"m": b.pendulum_mass_kg, "M": b.cart_mass_kg, "L": b.length_m,
                "g": b.gravity_m_s2, "d": b.damping_n_s_m, "d_force": dist.force_n,
                "d_start": dist.start_s, "d_end": dist.start_s + dist.duration_s}

    def design_params(self, sc) -> dict[str, float]:
        return dict(self.params(sc), d_force=0.0)

    def x0(self, sc: CartScenario) -> tuple[float, ...]:
        i = sc.initial
        return i.x_m, i.v_m_s, i.theta_rad, i.omega_rad_s

    def truth_fields(self, plant) -> dict[str, float]:
        x, v, theta, omega = plant.x
        return {"x_m": x, "v_m_s": v, "theta_rad": theta, "omega_rad_s": omega,
                "force_cmd_n": float(plant.actuators.command[0]),
                "force_n": float(plant.actuators.position[0]),
                "disturbance_n": disturbance(plant.t_s, plant.params)}

    def paper_model(self, sc: CartScenario):
        """The document's printed linear model (eq. 3.38, Appendix A), slip included."""
        b = sc.cart
        m, M, L, g = b.pendulum_mass_kg, b.cart_mass_kg, b.length_m, b.gravity_m_s2
        a = [[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, -m * g / M, 0.0], [0.0, 0.0, 0.0, 1.0],
             [0.0, 0.0, (m + M) * g / (m * L), 0.0]]
        return a, [[0.0], [1.0 / M], [0.0], [-1.0 / (m * L)]]

    def validate(self, sc: CartScenario) -> None:
        super().validate(sc)
        a = sc.drive
        positive(sc, a.force_limit_n, "[drive] force_limit_n")
        nonnegative(sc, a.rate_limit_n_s, "[drive] rate_limit_n_s")
        nonnegative(sc, a.time_constant_s, "[drive] time_constant_s")
        b = sc.cart
        positive(sc, b.cart_mass_kg, "[cart] cart_mass_kg")
        positive(sc, b.pendulum_mass_kg, "[cart] pendulum_mass_kg")
        positive(sc, b.length_m, "[cart] length_m")
        positive(sc, b.gravity_m_s2, "[cart] gravity_m_s2")
        nonnegative(sc, b.damping_n_s_m, "[cart] damping_n_s_m")
        d = sc.disturbance
        nonnegative(sc, d.start_s, "[disturbance] start_s")
        nonnegative(sc, d.duration_s, "[disturbance] duration_s")


VEHICLE = CartPendulumSpec()
