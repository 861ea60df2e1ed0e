"""The tPVTOL of seed 003 (SPEC section 8): a planar multirotor (body B) carrying a one-axis
camera positioner (C) in the vertical plane, flown by its two rotor thrusts and the camera
joint's torque.

State, the document's eq. 29 in its order: ``[theta_B, theta_B', theta_C, theta_C', x_C,
x_C', z_C, z_C']``: the body's pitch, the camera's inertial tilt and the camera frame's
position, x forward and z up. An angle is positive from +x toward -z (a rotation about +y),
so the thrust ``f = f1 + f2`` pushes along ``(sin theta_B, cos theta_B)`` and the camera
hangs at ``x_C = x_B + l2 cos(theta_C) - l12 sin(theta_B)``,
``z_C = z_B - l2 sin(theta_C) - l12 cos(theta_B)`` (eq. 2).

Equations of motion, derived by Lagrange's method from the document's energies (eqs. 4-6;
``tests/test_tpvtol.py`` derives them with ``sympy.physics.mechanics``), with
``m = m_B + m_C``, ``mu = m_B m_C / m`` and ``theta_CB = theta_C - theta_B``::

    a1 theta_B'' + a3 (sin(theta_CB) theta_C'' + cos(theta_CB) theta_C'^2) = tau_B - tau_CB
    a2 theta_C'' + a3 (sin(theta_CB) theta_B'' - cos(theta_CB) theta_B'^2)
                                                      = tau_CB + a4 f cos(theta_CB)
    m x_C'' = f sin(theta_B) - m_B (l12 (c_B theta_B'' - s_B theta_B'^2)
                                    + l2 (s_C theta_C'' + c_C theta_C'^2))
    m z_C'' = f cos(theta_B) - m g + m_B l12 (s_B theta_B'' + c_B theta_B'^2)
                                    - m_B l2 (c_C theta_C'' - s_C theta_C'^2)

    a1 = I_CMB + mu l12^2, a2 = I_C + mu l2^2, a3 = mu l12 l2, a4 = m_C l2 / m

The translational pair is the document's eq. 13 and the first rotational one its eq. 14;
its second rotational equation differs in three places (docs/vehicles.md): ``a2`` with
``- mu l2^2``, ``+ cos(theta_CB) theta_B'^2``, and ``a4`` without the thrust ``f`` (a length
where a torque belongs; eqs. 20 and 24 have ``a4 f``).

Actuators: the rotors' thrusts f1, f2 (``[rotors]``; a fixed-pitch rotor pushes, never
pulls: a negative command is no thrust), ``tau_B = (f2 - f1) l`` with ``l`` the rotor arm,
and the camera joint's torque tau_CB (``[camera_motor]``). The flight starts in hover: the
actuators at the equilibrium of the initial state (eq. 15).

Sensors: an IMU at the body's centre of mass (pitch-rate gyro ``gyro_rad_s`` and the
specific force along the body's x and z axes, ``accel_x_m_s2``, ``accel_z_m_s2``), the
camera joint's encoder (``theta_cb_rad``), all at ``imu_rate_hz``; a position fix of the
body's centre of mass (``x_fix_m``, ``z_fix_m``, as a motion-capture system or a GNSS
receiver gives it) at its own rate (``[position_fix] rate_hz``): between two fixes the sample
carries the last one, and ``fix_age_s`` says how old it is (0 when it is new).

``[tpvtol]`` is the vehicle that flies; ``[model]``, the same fields, is what the controllers
believe it is (``--set tpvtol.camera_mass_kg=0.5`` changes the plant and not the controllers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Annotated

from bridge.wire import scenario as scn
from bridge.wire.contract import Message, doc
from bridge.wire.mavlink import mavlink2
from bridge.wire.scenario import Scenario, check
from bridge.wire.vehicle import Actuator, Model, Panel
from plant_server.sensors import ChannelConfig
from plant_server.vehicles._state_space import StateVehicleSpec, nonnegative, positive

UPSET_RAD = 1.5  # |theta_B| beyond this: the vehicle is lost, the flight ends ("upset")


@dataclass(frozen=True)
class TpvtolBody:
    """``[tpvtol]`` (the vehicle) and ``[model]`` (what the controllers take it to be): the
    document's Table 1, and the rotor arm it does not give. The joint's offset below the
    body's centre of mass is ``l12 = l1 + l11`` (docs/vehicles.md)."""

    camera_mass_kg: float  # m_C, the camera and its positioner
    body_mass_kg: float  # m_B, the multirotor without them
    body_inertia_kg_m2: float  # I_CMB, about the body's centre of mass
    camera_inertia_kg_m2: float  # I_C, of the camera and its link, about the camera frame
    l1_m: float
    l2_m: float  # the camera link: joint to the camera frame
    l11_m: float
    rotor_arm_m: float  # l: each rotor to the airframe's centre
    gravity_m_s2: float = 9.81

    @property
    def l12_m(self) -> float:
        return self.l1_m + self.l11_m


@dataclass(frozen=True)
class Rotors:
    """``[rotors]``: the two thrusts, each 0..thrust_limit_n."""

    thrust_limit_n: float  # f_max, the document's 2 m g
    rate_limit_n_s: float = 0.0  # 0: none
    time_constant_s: float = 0.0  # the motor and propeller's lag; 0: none


@dataclass(frozen=True)
class CameraMotor:
    """``[camera_motor]``: the positioner's joint torque."""

    torque_limit_n_m: float  # the document's 4 m_C g l2
    rate_limit_n_m_s: float = 0.0
    time_constant_s: float = 0.0


@dataclass(frozen=True)
class TpvtolState:
    """``[initial]``: a state of the vehicle (the document's x1..x8)."""

    theta_b_rad: float = 0.0
    omega_b_rad_s: float = 0.0
    theta_c_rad: float = 0.0
    omega_c_rad_s: float = 0.0
    x_c_m: float = 0.0
    vx_c_m_s: float = 0.0
    z_c_m: float = 0.0
    vz_c_m_s: float = 0.0


@dataclass(frozen=True)
class CameraReference:
    """``[reference]``: where the camera frame goes and the tilt it takes, from
    ``start_s``; before that, the initial state's."""

    x_c_m: float = 0.0
    z_c_m: float = 0.0
    theta_c_rad: float = 0.0
    start_s: float = 0.0


@dataclass(frozen=True)
class PositionFix:
    """``[position_fix]``: how often a fix comes (a divisor of imu_rate_hz)."""

    rate_hz: int = 50


@dataclass(frozen=True)
class TpvtolSensors:
    seed: int = 1
    gyro_rad_s: ChannelConfig = ChannelConfig()  # IMU: the body's pitch rate
    accel_x_m_s2: ChannelConfig = ChannelConfig()  # IMU: specific force, body x
    accel_z_m_s2: ChannelConfig = ChannelConfig()  # IMU: specific force, body z
    theta_cb_rad: ChannelConfig = ChannelConfig()  # the camera joint's encoder
    x_fix_m: ChannelConfig = ChannelConfig()  # the position fix of the body, x
    z_fix_m: ChannelConfig = ChannelConfig()  # and z


@dataclass(frozen=True)
class TpvtolSettle:
    """``[settle]``: the band around the reference each state must stay in to count as
    settled; a state left out is not checked."""

    theta_b_rad: float | None = None
    omega_b_rad_s: float | None = None
    theta_c_rad: float | None = None
    omega_c_rad_s: float | None = None
    x_c_m: float | None = None
    vx_c_m_s: float | None = None
    z_c_m: float | None = None
    vz_c_m_s: float | None = None


@dataclass(frozen=True, kw_only=True)
class TpvtolScenario(Scenario):
    tpvtol: TpvtolBody
    model: TpvtolBody
    rotors: Rotors
    camera_motor: CameraMotor
    initial: TpvtolState = TpvtolState()
    reference: CameraReference = CameraReference()
    position_fix: PositionFix = PositionFix()
    sensors: TpvtolSensors = TpvtolSensors()
    settle: TpvtolSettle = TpvtolSettle()


class TpvtolSample(Message, frozen=True):
    """The IMU, the camera encoder and the newest position fix, in SI units."""

    seq: Annotated[int, doc("sample counter, +1 per sample")]
    t_ns: Annotated[int, doc("simulated time of the sample [ns]")]
    gyro_rad_s: Annotated[float, doc("IMU gyro: the body's pitch rate [rad/s]")]
    accel_x_m_s2: Annotated[float, doc("IMU accelerometer: specific force, body x [m/s^2]")]
    accel_z_m_s2: Annotated[float, doc("IMU accelerometer: specific force, body z [m/s^2]")]
    theta_cb_rad: Annotated[float, doc("camera joint encoder: theta_C - theta_B [rad]")]
    x_fix_m: Annotated[float, doc("position fix of the body's centre of mass, x [m]")]
    z_fix_m: Annotated[float, doc("position fix of the body's centre of mass, z (up) [m]")]
    fix_age_s: Annotated[float, doc("how old the fix is: 0 when new, held between fixes [s]")]


class TpvtolTruth(Message, frozen=True):
    seq: int
    t_ns: Annotated[int, doc("simulated time [ns]")]
    theta_b_rad: Annotated[float, doc("body pitch [rad]")]
    omega_b_rad_s: Annotated[float, doc("body pitch rate [rad/s]")]
    theta_c_rad: Annotated[float, doc("camera tilt, inertial [rad]")]
    omega_c_rad_s: Annotated[float, doc("camera tilt rate [rad/s]")]
    x_c_m: Annotated[float, doc("camera frame, x [m]")]
    vx_c_m_s: Annotated[float, doc("camera frame, x speed [m/s]")]
    z_c_m: Annotated[float, doc("camera frame, z (up) [m]")]
    vz_c_m_s: Annotated[float, doc("camera frame, z speed [m/s]")]
    theta_cb_rad: Annotated[float, doc("camera joint angle theta_C - theta_B [rad]")]
    x_b_m: Annotated[float, doc("body centre of mass, x [m]")]
    z_b_m: Annotated[float, doc("body centre of mass, z [m]")]
    f1_cmd_n: Annotated[float, doc("rotor 1 thrust commanded [N]")]
    f2_cmd_n: Annotated[float, doc("rotor 2 thrust commanded [N]")]
    tau_cb_cmd_n_m: Annotated[float, doc("camera joint torque commanded [N m]")]
    f1_n: Annotated[float, doc("rotor 1 thrust [N]")]
    f2_n: Annotated[float, doc("rotor 2 thrust [N]")]
    tau_cb_n_m: Annotated[float, doc("camera joint torque [N m]")]
    tau_b_n_m: Annotated[float, doc("rotor torque on the body, (f2 - f1) l [N m]")]


def body_params(b: TpvtolBody) -> dict[str, float]:
    """The parameters of ``dynamics`` for a ``[tpvtol]`` or ``[model]`` table."""
    m_b, m_c, l12, l2 = b.body_mass_kg, b.camera_mass_kg, b.l12_m, b.l2_m
    m = m_b + m_c
    mu = m_b * m_c / m
    return {"m_b": m_b, "m_c": m_c, "m": m, "l12": l12, "l2": l2, "l": b.rotor_arm_m,
            "g": b.gravity_m_s2, "a1": b.body_inertia_kg_m2 + mu * l12 * l12,
            "a2": b.camera_inertia_kg_m2 + mu * l2 * l2, "a3": mu * l12 * l2,
            "a4": m_c * l2 / m}


def accelerations(x: tuple, u: tuple, p: dict) -> tuple[float, float, float, float]:
    """(theta_B'', theta_C'', x_C'', z_C'') of the state ``x`` under the actuators ``u``."""
    th_b, w_b, th_c, w_c = x[0], x[1], x[2], x[3]
    f1 = u[0] if u[0] > 0.0 else 0.0  # a rotor pushes, never pulls
    f2 = u[1] if u[1] > 0.0 else 0.0
    tau_cb = u[2]
    f = f1 + f2
    tau_b = (f2 - f1) * p["l"]
    a1, a2, a3, a4 = p["a1"], p["a2"], p["a3"], p["a4"]
    s, c = math.sin(th_c - th_b), math.cos(th_c - th_b)
    # the rotational pair: [[a1, a3 s], [a3 s, a2]] [theta_B'', theta_C''] = [r1, r2]
    r1 = tau_b - tau_cb - a3 * c * w_c * w_c
    r2 = tau_cb + a4 * f * c + a3 * c * w_b * w_b
    det = a1 * a2 - a3 * a3 * s * s
    dd_b = (a2 * r1 - a3 * s * r2) / det
    dd_c = (a1 * r2 - a3 * s * r1) / det
    sb, cb, sc, cc = math.sin(th_b), math.cos(th_b), math.sin(th_c), math.cos(th_c)
    m, m_b, l12, l2 = p["m"], p["m_b"], p["l12"], p["l2"]
    xdd = (f * sb - m_b * (l12 * (cb * dd_b - sb * w_b * w_b)
                           + l2 * (sc * dd_c + cc * w_c * w_c))) / m
    zdd = (f * cb - m * p["g"] + m_b * l12 * (sb * dd_b + cb * w_b * w_b)
           - m_b * l2 * (cc * dd_c - sc * w_c * w_c)) / m
    return dd_b, dd_c, xdd, zdd


def dynamics(t: float, x: tuple, u: tuple, p: dict) -> tuple[float, ...]:
    dd_b, dd_c, xdd, zdd = accelerations(x, u, p)
    return x[1], dd_b, x[3], dd_c, x[5], xdd, x[7], zdd


def body_position(x: tuple, p: dict) -> tuple[float, float]:
    """(x_B, z_B) of the body's centre of mass (eq. 2)."""
    return (x[4] + p["l12"] * math.sin(x[0]) - p["l2"] * math.cos(x[2]),
            x[6] + p["l12"] * math.cos(x[0]) + p["l2"] * math.sin(x[2]))


def specific_force(x: tuple, u: tuple, p: dict) -> tuple[float, float]:
    """What an accelerometer at the body's centre of mass reads, body axes (x forward, z
    along the thrust): its acceleration less gravity's, ``R(theta_B)^T (a_B + (0, g))``."""
    dd_b, dd_c, xdd, zdd = accelerations(x, u, p)
    th_b, w_b, th_c, w_c = x[0], x[1], x[2], x[3]
    sb, cb, sc, cc = math.sin(th_b), math.cos(th_b), math.sin(th_c), math.cos(th_c)
    l12, l2 = p["l12"], p["l2"]
    ax = xdd + l12 * (cb * dd_b - sb * w_b * w_b) + l2 * (sc * dd_c + cc * w_c * w_c)
    az = zdd - l12 * (sb * dd_b + cb * w_b * w_b) + l2 * (cc * dd_c - sc * w_c * w_c) \
        + p["g"]
    return cb * ax - sb * az, sb * ax + cb * az


def hover(theta_cb: float, p: dict) -> tuple[float, float, float]:
    """(f1, f2, tau_CB) that hold the vehicle level and at rest with the camera joint at
    ``theta_cb`` (eq. 15): ``f = m g``, ``tau_CB = -a4 f cos(theta_CB)``, ``tau_B = tau_CB``."""
    f = p["m"] * p["g"]
    tau_cb = -p["a4"] * f * math.cos(theta_cb)
    diff = tau_cb / p["l"]  # f2 - f1
    return 0.5 * (f - diff), 0.5 * (f + diff), tau_cb


IMU_SENSORS = ("gyro_rad_s", "accel_x_m_s2", "accel_z_m_s2", "theta_cb_rad")
FIX_SENSORS = ("x_fix_m", "z_fix_m")


class TpvtolSpec(StateVehicleSpec):
    kind = "tpvtol"
    description = "planar multirotor with a camera positioner (seed 003)"
    scenario = TpvtolScenario
    sample_name = "sample"
    sample = TpvtolSample
    truth = TpvtolTruth
    # The document's vehicle is a quadrotor seen in its plane (f1 and f2 are its front and
    # rear pairs); MAVLink has no two-rotor multirotor type.
    mav_type = mavlink2.MAV_TYPE_QUADROTOR
    default_law = "tpvtol-backstepping"
    states = ("theta_b_rad", "omega_b_rad_s", "theta_c_rad", "omega_c_rad_s", "x_c_m",
              "vx_c_m_s", "z_c_m", "vz_c_m_s")
    sensor_names = IMU_SENSORS + FIX_SENSORS
    input_name = "actuators"  # jam and slow faults act on all three
    f = staticmethod(dynamics)

    @property
    def fault_targets(self) -> dict[str, tuple[str, ...]]:
        out = {name: scn.SENSOR_FAULTS for name in self.sensor_names}
        out["position_fix"] = ("off",)  # no new fix while it lasts: the age grows
        out["sample"] = scn.SAMPLE_FAULTS
        out["actuators"] = scn.ACTUATOR_FAULTS
        return out

    def actuators(self, sc: TpvtolScenario) -> tuple[Actuator, ...]:
        f_max = sc.rotors.thrust_limit_n
        return (Actuator("f1", "N", f_max), Actuator("f2", "N", f_max),
                Actuator("tau_cb", "N m", sc.camera_motor.torque_limit_n_m))

    def params(self, sc: TpvtolScenario) -> dict[str, float]:
        return body_params(sc.tpvtol)

    def design_params(self, sc: TpvtolScenario) -> dict[str, float]:
        return body_params(sc.model)

    def x0(self, sc: TpvtolScenario) -> tuple[float, ...]:
        i = sc.initial
        return tuple(getattr(i, name) for name in self.states)

    def operating_point(self, sc: TpvtolScenario):
        """Hover at the reference, level (theta_CB = theta_C), the camera at its tilt."""
        r = sc.reference
        x = (0.0, 0.0, r.theta_c_rad, 0.0, r.x_c_m, 0.0, r.z_c_m, 0.0)
        return x, hover(r.theta_c_rad, self.design_params(sc))

    def model(self, sc: TpvtolScenario) -> Model:
        x0, u0 = self.operating_point(sc)
        return Model(f=dynamics, states=self.states, inputs=("f1", "f2", "tau_cb"),
                     params=self.design_params(sc), x0=x0, u0=u0)

    def truth_fields(self, plant) -> dict[str, float]:
        x, p = plant.x, plant.params
        cmd, pos = plant.actuators.command, plant.actuators.position
        xb, zb = body_position(x, p)
        f1, f2 = max(pos[0], 0.0), max(pos[1], 0.0)
        return dict(zip(self.states, x, strict=True), theta_cb_rad=x[2] - x[0], x_b_m=xb,
                    z_b_m=zb, f1_cmd_n=cmd[0], f2_cmd_n=cmd[1], tau_cb_cmd_n_m=cmd[2],
                    f1_n=f1, f2_n=f2, tau_cb_n_m=pos[2], tau_b_n_m=(f2 - f1) * p["l"])

    def plant(self, sc: TpvtolScenario):
        from plant_server.vehicles._tpvtol_plant import build

        return build(self, sc)

    def study_metrics(self, sc, truth: list, control: list, law):
        from plant_server.vehicles._tpvtol_metrics import study_metrics

        return study_metrics(self, sc, truth, control, law)

    def panels(self, sc) -> tuple[Panel, ...]:
        f_max = sc.rotors.thrust_limit_n
        return (
            Panel("rotors [N]", (("f1", "commands", "0", 1.0, "step"),
                                 ("f2", "commands", "1", 1.0, "step")), f_max),
            Panel("tau_CB [N m]", (("tau_cb", "commands", "2", 1.0, "step"),),
                  sc.camera_motor.torque_limit_n_m),
            Panel("angles [rad]", (("theta_B", "truth", "theta_b_rad", 1.0, "line"),
                                   ("theta_C", "truth", "theta_c_rad", 1.0, "line"))),
            Panel("camera x, z [m]", (("x_C", "truth", "x_c_m", 1.0, "line"),
                                      ("z_C", "truth", "z_c_m", 1.0, "line"))),
        )

    def validate(self, sc: TpvtolScenario) -> None:
        super().validate(sc)
        for section in ("tpvtol", "model"):
            b = getattr(sc, section)
            for f in fields(b):
                v = getattr(b, f.name)
                if f.name == "l11_m":
                    nonnegative(sc, v, f"[{section}] {f.name}")
                else:
                    positive(sc, v, f"[{section}] {f.name}")
            p = body_params(b)
            check(sc, p["a2"] > 0 and p["a1"] * p["a2"] > p["a3"] ** 2, f"[{section}]",
                  "its inertias give no positive-definite mass matrix")
        positive(sc, sc.rotors.thrust_limit_n, "[rotors] thrust_limit_n")
        positive(sc, sc.camera_motor.torque_limit_n_m, "[camera_motor] torque_limit_n_m")
        for name in ("rate_limit_n_s", "time_constant_s"):
            nonnegative(sc, getattr(sc.rotors, name), f"[rotors] {name}")
        for name in ("rate_limit_n_m_s", "time_constant_s"):
            nonnegative(sc, getattr(sc.camera_motor, name), f"[camera_motor] {name}")
        rate, imu = sc.position_fix.rate_hz, sc.timing.imu_rate_hz
        check(sc, rate > 0 and imu % rate == 0, "[position_fix] rate_hz",
              f"must divide imu_rate_hz ({imu}), got {rate}")
        fix_period = 1.0 / rate if rate > 0 else 1.0
        for name in FIX_SENSORS:
            check(sc, scn.whole(getattr(sc.sensors, name).delay_s / fix_period),
                  f"[sensors.{name}] delay_s",
                  f"must be a whole number of fix periods ({fix_period:g} s)")
        nonnegative(sc, sc.reference.start_s, "[reference] start_s")
        hold = hover(sc.initial.theta_c_rad - sc.initial.theta_b_rad, self.params(sc))
        check(sc, max(hold[:2]) <= sc.rotors.thrust_limit_n and min(hold[:2]) >= 0.0,
              "[rotors] thrust_limit_n", f"cannot hover the vehicle (needs {hold[0]:.3g} and "
              f"{hold[1]:.3g} N)")


def upset(plant, until: str) -> str | None:
    th = plant.x[0]
    return "upset" if not abs(th) < UPSET_RAD else None


VEHICLE = TpvtolSpec()
