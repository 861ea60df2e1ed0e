"""Seed 000's Falcon-style two-stage booster (SPEC section 7, the document's chapters 4-5): a
planar rigid body in the pitch plane, attitude held by gimballing its engines.

State ``[x, z, vx, vz, theta, q]``: downrange and height [m], their rates, pitch above the
horizon [rad] and its rate. Forces and moment, with the relative wind
``v_r = (vx - w(z, t), vz)``, ``gamma = atan2(v_r)``, ``alpha = theta - gamma``::

    m v'  = T (cos(theta + delta), sin(theta + delta)) - D v_r/|v_r| + N n + m g(z)
    I q'  = l_cp N - l_T T sin(delta)
    T     = n_e (T_vac - p_a(z) A_e)        (eq. 5.4: mdot v_e + (p_e - p_a) A_e per engine)
    D     = qbar S C_D(M),   N = qbar S C_Na sin(alpha),   n = (-sin theta, cos theta)

``delta`` is the gimbal's angle (positive turns the thrust counter-clockwise, which pitches the
nose down about the centre of mass), ``l_T`` the gimbal's distance behind the centre of mass,
``l_cp`` the centre of pressure's distance ahead of it: ahead, so the airframe is unstable, as
the document's inverted pendulum says. Gravity is the point mass's, ``mu / (R + z)^2`` with
Earth's mu (the document's appendix has 3.956e14, a slip: SPEC section 7), over a flat earth.
The ambient pressure and density are the ISA's (above its 84.85 km, extended exponentially).

Mass and inertia follow the propellant. Each stage is a uniform cylinder of structure (its
dry mass over its length) and a uniform column of propellant filling its tank from the bottom
in proportion to what is left; the payload a uniform cylinder under the fairing. The centre
of mass and the pitch inertia (``m (L^2/12 + r^2/4)`` each, moved to the common centre of mass)
are computed from those at every step; what flows out of the engines does not otherwise act
(no jet damping). Masses are the document's tables 4-6 and 4-7; the engines nine Merlin 1D on
the first stage, one on the second (table 4-2: 845 kN at sea level, 981 kN in vacuum each),
each at 266.89 kg/s, the low end of table 4-7's range, which empties the first stage in
164.7 s (the document: 162-165.6 s). The first stage separates at its burnout (a
``staging`` event), the second lights ``coast_s`` later (``ignition``); the gimbal's limit
is the stage's (5 deg, then 15 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np

from bridge.wire.contract import Message, doc
from bridge.wire.mavlink import mavlink2
from bridge.wire.scenario import Scenario, check
from bridge.wire.vehicle import Actuator, Model, Panel, reference_at, state_study_metrics
from plant_server.sensors import ChannelConfig
from plant_server.vehicles import _booster_kernel as kn
from plant_server.vehicles._booster_kernel import MU_EARTH, R_EARTH
from plant_server.vehicles._state_space import StateVehicleSpec, nonnegative, positive


@dataclass(frozen=True)
class Stage:
    """``[stage1]``, ``[stage2]``: a stage's structure, propellant and engines."""

    length_m: float
    dry_mass_kg: float
    propellant_kg: float
    tank_bottom_m: float  # where its tank starts, above the stage's bottom
    tank_length_m: float
    engines: int
    engine_mass_flow_kg_s: float  # per engine
    thrust_vacuum_n: float  # per engine
    thrust_sea_level_n: float  # per engine: sets the nozzle exit area, (T_vac - T_sl) / p0
    gimbal_limit_deg: float  # the most the engines turn
    gimbal_above_bottom_m: float = 0.0  # the gimbal point's height above the stage's bottom


@dataclass(frozen=True)
class Body:
    """``[booster]``: what is not a stage."""

    diameter_m: float
    payload_kg: float
    payload_length_m: float  # the payload's span, under the nose
    nose_to_payload_m: float  # from the nose down to the payload's top
    cp_from_nose_m: float  # the centre of pressure, below the nose
    normal_force_slope_per_rad: float  # C_N alpha
    drag_table: Path  # CSV mach,cd
    coast_s: float = 2.0  # from separation to the second stage's ignition
    launch_pitch_deg: float = 90.0


@dataclass(frozen=True)
class Gimbal:
    """``[gimbal]``: the engines' actuator (its limit is the stage's)."""

    rate_limit_deg_s: float
    time_constant_s: float


@dataclass(frozen=True)
class Wind:
    """``[wind]``: a horizontal wind (towards +x) against height, linear between the table's
    points and held beyond, and a one-minus-cosine gust on top of it."""

    altitudes_m: list[float] = (0.0,)
    speeds_m_s: list[float] = (0.0,)
    gust_m_s: float = 0.0
    gust_start_s: float = 0.0
    gust_duration_s: float = 0.0


@dataclass(frozen=True)
class BoosterState:
    """``[reference]``: the attitude held (90 deg: vertical), or a pitch programme: the
    pitch at mission times (``programme_met_s``, ``programme_pitch_deg``), linear between
    them, held before the first and after the last (a controller follows it with
    ``reference_over = "met_s"``)."""

    pitch_rad: float = math.pi / 2
    pitch_rate_rad_s: float = 0.0
    programme_met_s: list[float] = ()
    programme_pitch_deg: list[float] = ()


@dataclass(frozen=True)
class BoosterSensors:
    seed: int = 1
    pitch_rad: ChannelConfig = ChannelConfig()  # the inertial navigation's attitude
    pitch_rate_rad_s: ChannelConfig = ChannelConfig()  # the rate gyro


@dataclass(frozen=True)
class BoosterSettle:
    pitch_rad: float | None = None
    pitch_rate_rad_s: float | None = None


@dataclass(frozen=True, kw_only=True)
class BoosterScenario(Scenario):
    booster: Body
    stage1: Stage
    stage2: Stage
    gimbal: Gimbal
    wind: Wind = Wind()
    reference: BoosterState = BoosterState()
    sensors: BoosterSensors = BoosterSensors()
    settle: BoosterSettle = BoosterSettle()


class BoosterSample(Message, frozen=True):
    """What the flight computer reads: attitude, rate, its mission clock, the stage."""

    seq: Annotated[int, doc("sample counter, +1 per sample")]
    t_ns: Annotated[int, doc("simulated time of the sample [ns]")]
    pitch_rad: Annotated[float, doc("pitch above the horizon, inertial navigation [rad]")]
    pitch_rate_rad_s: Annotated[float, doc("pitch rate, rate gyro [rad/s]")]
    met_s: Annotated[float, doc("mission elapsed time since liftoff [s]")]
    stage: Annotated[float, doc("the stage flying: 1 or 2 (separation switch)")]


class BoosterTruth(Message, frozen=True):
    seq: int
    t_ns: Annotated[int, doc("simulated time [ns]")]
    x_m: Annotated[float, doc("downrange [m]")]
    z_m: Annotated[float, doc("height [m]")]
    vx_m_s: float
    vz_m_s: float
    pitch_rad: Annotated[float, doc("pitch above the horizon [rad]")]
    pitch_rate_rad_s: Annotated[float, doc("pitch rate [rad/s]")]
    alpha_rad: Annotated[float, doc("angle of attack to the relative wind [rad]")]
    qbar_pa: Annotated[float, doc("dynamic pressure [Pa]")]
    mach: float
    mass_kg: float
    thrust_n: float
    cm_m: Annotated[float, doc("centre of mass above the vehicle's bottom [m]")]
    inertia_kg_m2: Annotated[float, doc("pitch inertia about the centre of mass")]
    wind_m_s: Annotated[float, doc("horizontal wind at the vehicle [m/s]")]
    gimbal_cmd_rad: Annotated[float, doc("gimbal angle commanded [rad]")]
    gimbal_rad: Annotated[float, doc("gimbal angle [rad]")]
    stage: Annotated[float, doc("1 or 2")]


# --- the physics ------------------------------------------------------------------------------


# The equations are compiled (``_booster_kernel``): the plant integrates them 400,000 times a
# flight. These are the same numbers by name, for the truth record, the design and the tests.
# seconds between design points: the first stage's, the second's (in vacuum only its mass changes)
DESIGN_EVERY_S = (10.0, 40.0)
_MASS_FIELDS = ("stage", "mass", "cm", "inertia", "burning", "l_t", "l_cp", "limit")
_FORCE_FIELDS = ("pa", "rho", "wind", "vrx", "vrz", "speed", "qbar", "alpha", "mach",
                 "thrust", "drag", "normal", "moment")


def ambient(z: float) -> tuple[float, float, float]:
    """Pressure [Pa], density [kg/m^3], speed of sound [m/s] at height ``z``: the ISA, and
    above its top its last layer's temperature held, pressure falling exponentially."""
    return kn.ambient(z, kn.LAYERS)


def mass_properties(p: dict, t: float) -> dict[str, Any]:
    """Stage, mass, centre of mass, inertia, the burning stage's parameters (None while
    coasting), gimbal arm, centre of pressure arm and gimbal limit at time ``t`` (the mass
    flows are fixed, so all follow time)."""
    out = dict(zip(_MASS_FIELDS, kn.mass(t, kn.pack(p).k), strict=True))
    out["burning"] = {kn.S1: p["s1"], kn.S2: p["s2"]}.get(out["burning"])
    return out


def forces(t: float, x: tuple, u: tuple, p: dict) -> dict[str, float]:
    """Every force and moment on the vehicle at ``(t, x)`` with gimbal ``u[0]``."""
    packed = kn.pack(p)
    mp = kn.mass(t, packed.k)
    return dict(zip(_FORCE_FIELDS, kn.forces(t, tuple(x), u[0], *packed, kn.LAYERS, mp),
                    strict=True))


def dynamics(t: float, x: tuple, u: tuple, p: dict) -> tuple[float, ...]:
    """dx/dt at ``(t, x)`` with gimbal ``u[0]`` (the plant steps ``kn.rk4_step``)."""
    dx = np.zeros(6)
    kn.derivs(t, np.array(x, dtype=float), u[0], *kn.pack(p), kn.LAYERS, dx)
    return tuple(dx.tolist())


def pitch_model(p: dict, t: float, speed: float, z: float, packed: kn.Packed | None = None
                ) -> dict[str, float]:
    """The linear pitch dynamics at a point of the flight, ``theta'' = a (theta - gamma) +
    b delta`` for small angles (the design model: the short-period attitude, the path held):
    ``a = l_cp qbar S C_Na / I``, ``b = -l_T T / I``."""
    k = (packed or kn.pack(p)).k
    stage, mass, _, inertia, burning, l_t, l_cp, limit = kn.mass(t, k)
    pa, rho, _ = ambient(z)
    thrust = kn.thrust_at(pa, burning, k)
    qbar = 0.5 * rho * speed * speed
    return {"a": float(l_cp * qbar * p["area"] * p["cna"] / inertia),
            "b": float(-l_t * thrust / inertia), "qbar": float(qbar), "thrust": float(thrust),
            "stage": int(stage), "limit": float(limit), "mass": float(mass),
            "inertia": float(inertia)}


def programme(ref: BoosterState) -> tuple:
    """``[reference]``'s programme as ``(met_s, (pitch [rad], rate [rad/s]))`` points."""
    ts, ps = ref.programme_met_s, [math.radians(d) for d in ref.programme_pitch_deg]
    if not ts:
        return ()
    out = [(ts[0], (ps[0], 0.0))]
    for i in range(len(ts) - 1):
        slope = (ps[i + 1] - ps[i]) / (ts[i + 1] - ts[i])
        out += [(ts[i], (ps[i], slope)), (ts[i + 1], (ps[i + 1], slope))]
    out.append((ts[-1], (ps[-1], 0.0)))
    return tuple(out)


def _pitch_at(sc, points: tuple, t: float) -> float:
    """The reference pitch at mission time ``t``: the programme's, else the one held."""
    return reference_at(points, t)[0] if points else sc.reference.pitch_rad


def _pitch_f(t, x, u, p):
    return x[1], p["a"] * (x[0] - p["theta0"]) + p["b"] * u[0]


# --- the declaration ---------------------------------------------------------------------------


class BoosterSpec(StateVehicleSpec):
    kind = "booster"
    description = "seed 000's two-stage Falcon-style booster, pitch held by the gimbal (ch. 4-5)"
    scenario = BoosterScenario
    sample_name = "sample"
    sample = BoosterSample
    truth = BoosterTruth
    mav_type = mavlink2.MAV_TYPE_ROCKET
    default_law = "lqr"
    until = ("burnout", "staging")
    states = ("pitch_rad", "pitch_rate_rad_s")  # the attitude the flight software controls
    sensor_names = ("pitch_rad", "pitch_rate_rad_s")
    input_name = "gimbal"
    input_unit = "rad"
    f = staticmethod(dynamics)

    def actuator(self, sc: BoosterScenario) -> tuple[float, float, float]:
        limit = math.radians(max(sc.stage1.gimbal_limit_deg, sc.stage2.gimbal_limit_deg))
        return limit, math.radians(sc.gimbal.rate_limit_deg_s), sc.gimbal.time_constant_s

    def params(self, sc: BoosterScenario) -> dict[str, Any]:
        from plant_server.aero import read_drag_table

        b, w = sc.booster, sc.wind
        stages = {}
        for name, s in (("s1", sc.stage1), ("s2", sc.stage2)):
            stages[name] = {
                "length": s.length_m, "dry": s.dry_mass_kg, "prop": s.propellant_kg,
                "tank_bottom": s.tank_bottom_m, "tank_len": s.tank_length_m,
                "engines": s.engines, "mdot": s.engines * s.engine_mass_flow_kg_s,
                "t_vac": s.thrust_vacuum_n,
                "area": (s.thrust_vacuum_n - s.thrust_sea_level_n) / 101_325.0,
                "burn_s": s.propellant_kg / (s.engines * s.engine_mass_flow_kg_s),
                "limit": math.radians(s.gimbal_limit_deg), "gimbal_z": s.gimbal_above_bottom_m}
        return {"s1": stages["s1"], "s2": stages["s2"], "diameter": b.diameter_m,
                "area": math.pi * b.diameter_m ** 2 / 4.0, "payload": b.payload_kg,
                "payload_len": b.payload_length_m, "nose_to_payload": b.nose_to_payload_m,
                "cp_from_nose": b.cp_from_nose_m, "cna": b.normal_force_slope_per_rad,
                "cd": read_drag_table(b.drag_table), "coast_s": b.coast_s,
                "wind_z": list(w.altitudes_m), "wind_v": list(w.speeds_m_s),
                "gust": w.gust_m_s, "gust_t0": w.gust_start_s, "gust_dt": w.gust_duration_s}

    def design_params(self, sc) -> dict[str, Any]:
        return dict(self.params(sc), gust=0.0, wind_v=[0.0] * len(sc.wind.speeds_m_s))

    def x0(self, sc: BoosterScenario) -> tuple[float, ...]:
        return 0.0, 0.0, 0.0, 0.0, math.radians(sc.booster.launch_pitch_deg), 0.0

    def plant(self, sc):
        from plant_server.vehicles._booster_plant import BoosterPlant

        return BoosterPlant(sc, self)

    def truth_fields(self, plant) -> dict[str, float]:
        x, t, packed = plant.x, plant.t_s, plant.packed
        m = kn.mass(t, packed.k)
        mp = dict(zip(_MASS_FIELDS, m, strict=True))
        f = dict(zip(_FORCE_FIELDS, kn.forces(t, x, plant.actuators.position[0], *packed,
                                              kn.LAYERS, m), strict=True))
        out = {"x_m": x[0], "z_m": x[1], "vx_m_s": x[2], "vz_m_s": x[3], "pitch_rad": x[4],
               "pitch_rate_rad_s": x[5], "alpha_rad": f["alpha"], "qbar_pa": f["qbar"],
               "mach": f["mach"], "mass_kg": mp["mass"], "thrust_n": f["thrust"],
               "cm_m": mp["cm"], "inertia_kg_m2": mp["inertia"], "wind_m_s": f["wind"],
               "gimbal_cmd_rad": plant.actuators.command[0],
               "gimbal_rad": plant.actuators.position[0], "stage": mp["stage"]}
        # floats, also where the kernel runs as Python (NUMBA_DISABLE_JIT) and gives numpy's
        return {name: float(v) for name, v in out.items()}

    # --- design ---------------------------------------------------------------------------

    def model(self, sc: BoosterScenario) -> Model:
        """The pitch model at liftoff (the first design point)."""
        return next(self._design_points(sc, DESIGN_EVERY_S))[2]

    def design_points(self, sc: BoosterScenario, every_s: tuple[float, float] = DESIGN_EVERY_S):
        """``(stage, met_s, Model, gimbal limit)`` along the nominal flight: the thrust along
        the reference attitude (held, or the programme's), the angle of attack and the wind
        zero, a point mass integrated here at 0.05 s; the pitch model
        (``pitch_model``) taken every ``every_s`` seconds (the first stage's, the second's:
        in vacuum only the mass changes) and just before and after staging.
        This is the design's knowledge of the flight (the plant's own equations, the
        nominal conditions), as a launch vehicle's autopilot is designed on its reference
        trajectory."""
        return list(self._design_points(sc, every_s))

    def _design_points(self, sc: BoosterScenario, every_s: tuple[float, float]):
        """``design_points`` one at a time, each integrated only as far as it needs."""
        p = self.design_params(sc)
        packed = kn.pack(p)
        t1 = p["s1"]["burn_s"]
        t_end = t1 + p["coast_s"] + p["s2"]["burn_s"]
        t2 = t1 + p["coast_s"]
        times = sorted({*(k * every_s[0] for k in range(int(t1 // every_s[0]) + 1)),
                        *(t2 + 0.5 + k * every_s[1]
                          for k in range(int((t_end - t2) // every_s[1]) + 1)),
                        t1 - 1e-3, t_end - 1e-3})
        points = self.reference_points(sc)
        z = vx = vz = 0.0
        t, dt = 0.0, 0.05
        for target in times:
            while t < target - 1e-9:
                h = min(dt, target - t)
                theta = _pitch_at(sc, points, t)
                m = kn.mass(t, packed.k)
                pa, rho, a = ambient(z)
                thrust = kn.thrust_at(pa, m[kn.M_BURNING], packed.k)
                speed = math.hypot(vx, vz)
                drag = 0.5 * rho * speed * p["area"] * p["cd"](speed / a)  # over the speed
                g = MU_EARTH / (R_EARTH + z) ** 2
                ax = (thrust * math.cos(theta) - drag * vx) / m[kn.M_MASS]
                az = (thrust * math.sin(theta) - drag * vz) / m[kn.M_MASS] - g
                if z <= 0.0 and az < 0.0 and vz <= 0.0:
                    ax = az = 0.0
                vx, vz = vx + ax * h, vz + az * h
                z = max(z + vz * h, 0.0)
                t += h
            pm = pitch_model(p, t, math.hypot(vx, vz), z, packed)
            if pm["thrust"] <= 0.0:  # coasting: no control authority to design for
                continue
            theta = _pitch_at(sc, points, t)
            params = {"a": pm["a"], "b": pm["b"], "theta0": theta}
            yield (pm["stage"], t, Model(f=_pitch_f, states=self.states, inputs=("gimbal",),
                                         params=params, x0=(theta, 0.0), u0=(0.0,)),
                   pm["limit"])

    def reference_points(self, sc: BoosterScenario) -> tuple:
        """The pitch programme as a law follows it: ``(met_s, (pitch, pitch rate))``, the
        rate each segment's slope (two points at a time where it changes); () when the
        reference is held."""
        return programme(sc.reference)

    def actuators(self, sc) -> tuple[Actuator, ...]:
        return (Actuator("gimbal", "rad", self.actuator(sc)[0]),)

    # --- what the flight shows -------------------------------------------------------------

    def summary(self, sc, truth: list, control: list) -> dict[str, Any]:
        out = super().summary(sc, truth, control)
        q = max(truth, key=lambda r: r.qbar_pa)
        out.update(stages=stage_figures(sc, truth), max_qbar_pa=q.qbar_pa,
                   max_qbar_time_s=q.t_ns * 1e-9, final_altitude_m=truth[-1].z_m,
                   final_speed_m_s=math.hypot(truth[-1].vx_m_s, truth[-1].vz_m_s))
        return out

    def study_metrics(self, sc, truth: list, control: list, law):
        """The state vehicles' figures, and each stage's (``stage<k>_<figure>``)."""
        out, series = state_study_metrics(self, sc, truth, control, law)
        for k, figs in stage_figures(sc, truth).items():
            out.update({f"stage{k}_{name}": v for name, v in figs.items() if v is not None})
        return out, series

    def panels(self, sc) -> tuple[Panel, ...]:
        deg = 180.0 / math.pi
        return (
            Panel("pitch [deg]", (("pitch", "truth", "pitch_rad", deg, "line"),
                                  ("reference", "control", "reference[0]", deg, "dash"))),
            Panel("gimbal [deg]", (("command", "truth", "gimbal_cmd_rad", deg, "step"),
                                   ("angle", "truth", "gimbal_rad", deg, "line"))),
            Panel("alpha [deg]", (("angle of attack", "truth", "alpha_rad", deg, "line"),)),
            Panel("qbar [kPa]", (("qbar", "truth", "qbar_pa", 1e-3, "line"),)),
            Panel("height [km]", (("height", "truth", "z_m", 1e-3, "line"),)),
            Panel("wind [m/s]", (("wind", "truth", "wind_m_s", 1.0, "line"),)),
        )

    def validate(self, sc: BoosterScenario) -> None:
        super().validate(sc)
        for name in ("stage1", "stage2"):
            s = getattr(sc, name)
            for f in ("length_m", "dry_mass_kg", "propellant_kg", "tank_length_m",
                      "engine_mass_flow_kg_s", "thrust_vacuum_n", "thrust_sea_level_n",
                      "gimbal_limit_deg"):
                positive(sc, getattr(s, f), f"[{name}] {f}")
            check(sc, s.engines >= 1, f"[{name}] engines", "must be at least 1")
            check(sc, s.thrust_sea_level_n <= s.thrust_vacuum_n, f"[{name}] thrust_sea_level_n",
                  "must not exceed thrust_vacuum_n")
            check(sc, s.tank_bottom_m + s.tank_length_m <= s.length_m, f"[{name}] tank_length_m",
                  "the tank must fit in the stage")
        b = sc.booster
        for f in ("diameter_m", "payload_kg", "payload_length_m", "cp_from_nose_m"):
            positive(sc, getattr(b, f), f"[booster] {f}")
        nonnegative(sc, b.normal_force_slope_per_rad, "[booster] normal_force_slope_per_rad")
        nonnegative(sc, b.coast_s, "[booster] coast_s")
        positive(sc, sc.gimbal.rate_limit_deg_s, "[gimbal] rate_limit_deg_s")
        nonnegative(sc, sc.gimbal.time_constant_s, "[gimbal] time_constant_s")
        w = sc.wind
        check(sc, len(w.altitudes_m) == len(w.speeds_m_s) and all(
            b > a for a, b in zip(w.altitudes_m, w.altitudes_m[1:], strict=False)),
            "[wind] altitudes_m", "one speed per altitude, altitudes increasing")
        nonnegative(sc, w.gust_duration_s, "[wind] gust_duration_s")
        r = sc.reference
        ts, ps = r.programme_met_s, r.programme_pitch_deg
        check(sc, len(ts) == len(ps) and len(ts) != 1, "[reference] programme_met_s",
              "one pitch per time (programme_pitch_deg), two or more points")
        check(sc, all(b > a for a, b in zip(ts, ts[1:], strict=False)) and
              all(t >= 0.0 for t in ts), "[reference] programme_met_s",
              "times from 0 on, increasing")
        check(sc, all(0.0 < d <= 180.0 for d in ps), "[reference] programme_pitch_deg",
              "pitch above the horizon, in (0, 180] deg")


def stage_figures(sc, truth: list) -> dict[str, dict[str, float | None]]:
    """Per stage flown: the largest gimbal angle [deg], the largest pitch error from the
    reference while its engines burn [deg] (all of the stage's rows if they never did), and
    its burnout time [s] (None while still burning). A flight that ends at ``staging`` has
    not flown the second stage: its one row, the instant of separation, is not counted."""
    stages = {}
    points = programme(sc.reference)
    for k in (1, 2):
        rows = [r for r in truth if r.stage == k]
        if not rows or rows[0] is truth[-1]:
            continue
        burning = [r for r in rows if r.thrust_n > 0.0]
        ended = burning and burning[-1] is not truth[-1]
        stages[str(k)] = {
            "max_abs_gimbal_deg": math.degrees(max(abs(r.gimbal_rad) for r in rows)),
            "max_abs_attitude_error_deg": math.degrees(max(
                abs(r.pitch_rad - _pitch_at(sc, points, r.t_ns * 1e-9))
                for r in burning or rows)),
            "burnout_s": burning[-1].t_ns * 1e-9 if ended else None,
        }
    return stages


VEHICLE = BoosterSpec()
