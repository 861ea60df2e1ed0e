"""The rocket of the thesis: 3-DOF point-mass flight and 1-DOF roll, fins on servos.

Scenarios: ``vanguard`` (the VANGUARD CTU student rocket, SPEC section 1) and ``ksp`` (the
thesis's Kerbal Space Program test rocket, SPEC section 3). Its flight software is the roll-rate
loop of ``flightsw.laws.roll``. This module holds the vehicle's declarations: its scenario
sections, its sample and truth messages, its actuators, faults and end conditions, its
summary and HIL mapping. The simulation is ``_rocket_plant.RocketPlant`` (equations there),
built by ``VEHICLE.plant(sc)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from bridge.wire import scenario as scn
from bridge.wire.atmosphere import isa
from bridge.wire.contract import Message, Vec3, doc
from bridge.wire.mavlink import mavlink2
from bridge.wire.scenario import Scenario, check, whole
from bridge.wire.units import ACCEL_UNITS, AXES, RATE_UNITS, from_body, to_body
from bridge.wire.vehicle import Actuator, Panel, VehicleSpec

# --- scenario sections -----------------------------------------------------------------------


@dataclass(frozen=True)
class Vehicle:
    length_m: float
    outer_diameter_m: float
    reference_area_m2: float  # frontal cross-section used with the drag coefficient
    dry_mass_kg: float
    wet_mass_kg: float
    launch_angle_deg: float  # flight-path angle on the rail
    heading_deg: float
    launch_rail_m: float  # gamma is held while the rocket is on the rail


@dataclass(frozen=True)
class Motor:
    thrust_curve: Path  # RASP .eng file, sea-level thrust
    burn_time_s: float  # mass falls linearly from wet to dry over this time
    nozzle_exit_area_m2: float  # for the back-pressure correction
    scale: float = 1.0  # multiplies the thrust curve (a motor's spread in total impulse)


@dataclass(frozen=True)
class Aero:
    drag_table: Path  # CSV: mach,cd
    drag_scale: float = 1.0  # multiplies every drag coefficient of the table


@dataclass(frozen=True)
class Roll:
    stabiliser_area_m2: float  # S in the roll-damping derivative
    root_chord_m: float
    taper_ratio: float
    cl_alpha_per_rad: float
    cd0_per_rad: float
    reference_length_m: float  # l in the damping term
    fin_arm_m: float  # l_a, control-surface moment arm
    fin_area_m2: float  # S_a, control-surface area (all movable fins together)
    cl_delta_per_rad: float  # control-surface effectiveness Cl_da
    fin_moment_sign: int  # +1: positive deflection gives positive roll rate; -1: negative
    misalignment: float  # constant disturbance ("error" in the thesis's roll equation)
    initial_roll_rate_rad_s: float


@dataclass(frozen=True)
class Fins:
    count: int
    max_deflection_deg: float

    @property
    def max_deflection_rad(self) -> float:
        return math.radians(self.max_deflection_deg)


@dataclass(frozen=True)
class RollTransferFunction:
    """The roll channel as an identified transfer function instead of physics: roll rate
    [rad/s] = num(s)/den(s) * (fin + disturbance) / input_unit (coefficients in descending
    powers of s). The thesis's KSP rocket: -2.4 / ((2.25 s + 1)(0.4 s + 1)) per 10 deg."""

    num: list[float]
    den: list[float]
    input_unit_deg: float  # the fin deflection that the transfer function's unit input means
    disturbance_deg: float = 0.0  # constant moment, as the fin deflection it equals
    initial_roll_rate_rad_s: float = 0.0


@dataclass(frozen=True)
class FixedCondition:
    """Hold the vehicle at one flight condition: mass, speed and dynamic pressure fixed, the
    flight path frozen, only roll and the fins moving (the thesis's identification runs,
    its table 4.1). Needs the physics roll model ([roll])."""

    mass_kg: float
    speed_m_s: float
    qbar_pa: float


@dataclass(frozen=True)
class Atmosphere:
    model: str = "isa"  # "isa" (ISO 2533) or "exponential" (rho0 exp(-h / H), KSP's)
    rho0_kg_m3: float = 1.225
    scale_height_m: float = 7000.0
    p0_pa: float = 101_325.0
    speed_of_sound_m_s: float = 340.29  # exponential model only


@dataclass(frozen=True)
class InertialSensor:
    """A gyroscope or accelerometer as mounted on the vehicle. Values in the sensor's unit."""

    unit: str  # gyro: "rad/s" or "deg/s"; accelerometer: "m/s^2" or "g"
    axes: list[str] = ("+x", "+y", "+z")  # body axis (and sign) each sensor axis measures
    noise_std: float = 0.0  # white noise, one sigma per sample
    bias: float = 0.0  # constant offset on every axis
    scale_error: float = 0.0  # reading = (1 + scale_error) * true
    resolution: float = 0.0  # quantisation step (LSB); 0: none
    range: float = 0.0  # saturation, +-range; 0: none
    delay_s: float = 0.0  # reading is this old (a whole number of IMU periods)


@dataclass(frozen=True)
class Gyro(InertialSensor):
    unit: str = "rad/s"


@dataclass(frozen=True)
class Accelerometer(InertialSensor):
    unit: str = "m/s^2"


@dataclass(frozen=True)
class Barometer:
    noise_std_m: float = 0.0
    bias_m: float = 0.0
    resolution_m: float = 0.0
    delay_s: float = 0.0


@dataclass(frozen=True)
class Pitot:
    """A pitot-static probe's differential pressure: the impact pressure
    ``q_c = p ((1 + 0.2 M^2)^3.5 - 1)``, which is qbar at low Mach and about 9 % more at
    Mach 0.6. A scheduled controller reads its dynamic pressure from it."""

    noise_std_pa: float = 0.0
    bias_pa: float = 0.0
    resolution_pa: float = 0.0


@dataclass(frozen=True)
class Sensors:
    seed: int = 1  # every noise source draws from generators seeded from this
    gyro: Gyro = Gyro()
    accel: Accelerometer = Accelerometer()
    baro: Barometer = Barometer()
    pitot: Pitot = Pitot()


@dataclass(frozen=True)
class Servo:
    """A position servo per fin (the Vanguard flies Waveshare ST3215 serial-bus servos)."""

    model: str = "ideal"  # "ideal": the fin is where it is commanded
    steps_per_turn: int = 4096  # position resolution of the target
    max_rate_deg_s: float = 0.0  # speed limit; 0: none
    time_constant_s: float = 0.0  # first-order response lag; 0: none
    deadband_steps: int = 0  # the servo does not move for an error below this


@dataclass(frozen=True, kw_only=True)
class RocketScenario(Scenario):
    vehicle: Vehicle
    motor: Motor
    aero: Aero
    fins: Fins
    roll: Roll | None = None  # exactly one of roll and roll_tf
    roll_tf: RollTransferFunction | None = None
    fixed_condition: FixedCondition | None = None
    atmosphere: Atmosphere = Atmosphere()
    sensors: Sensors = Sensors()
    servo: Servo = Servo()


# --- messages --------------------------------------------------------------------------------


class ImuSample(Message, frozen=True):
    """One IMU sample as the flight computer's sensors deliver it: in the sensors' own axes
    and units (scenario ``[sensors.*]``), not the body frame. Turning it into a body roll rate
    is the flight software's job (``flightsw.laws.roll``)."""

    seq: Annotated[int, doc("sample counter, +1 per sample")]
    t_ns: Annotated[int, doc("simulated time of the sample [ns]")]
    gyro: Annotated[Vec3, doc("angular rate, sensor axes, in the gyro's unit "
                              "(rad/s or deg/s, scenario [sensors.gyro])")]
    accel: Annotated[Vec3, doc("specific force, sensor axes, in the accelerometer's unit "
                               "(m/s^2 or g)")]
    baro_alt_m: Annotated[float, doc("barometric altitude above the launch site [m]")]
    diff_pressure_pa: Annotated[float, doc("pitot-static differential (impact) pressure "
                                           "[Pa]")] = 0.0


class VehicleTruth(Message, frozen=True):
    """The plant's true state, for the log and the summary. Flight software never reads it."""

    seq: int
    t_ns: Annotated[int, doc("simulated time [ns]")]
    altitude_m: Annotated[float, doc("height above the launch site [m]")]
    downrange_m: Annotated[float, doc("horizontal distance from the launch site [m]")]
    speed_m_s: Annotated[float, doc("airspeed (no wind) [m/s]")]
    flight_path_deg: Annotated[float, doc("flight-path angle above the horizon [deg]")]
    mach: float
    qbar_pa: Annotated[float, doc("dynamic pressure [Pa]")]
    mass_kg: float
    thrust_n: Annotated[float, doc("thrust, back-pressure corrected [N]")]
    drag_n: Annotated[float, doc("axial drag [N]")]
    roll_rate_rad_s: Annotated[float, doc("true roll rate about the body x axis [rad/s]")]
    roll_angle_rad: Annotated[float, doc("roll angle since launch [rad]")]
    fin_cmd_rad: Annotated[float, doc("last fin deflection command received [rad]")]
    fin_pos_rad: Annotated[float, doc("fin deflection the plant applies [rad]")]


# --- the declaration -------------------------------------------------------------------------

HIL_SENSOR_BYTES = 74  # one HIL_SENSOR frame on the wire (MAVLink 2, unsigned)


class RocketSpec(VehicleSpec):
    kind = "rocket"
    description = "3-DOF point-mass flight with 1-DOF roll, fins on servos (thesis ch. 2-5)"
    scenario = RocketScenario
    sample_name = "imu"
    sample = ImuSample
    truth = VehicleTruth
    mav_type = mavlink2.MAV_TYPE_ROCKET
    default_law = "roll"
    until = ("apogee", "landing")
    fault_targets = {"gyro": scn.SENSOR_FAULTS, "imu": scn.SAMPLE_FAULTS,
                     "servo": scn.ACTUATOR_FAULTS}
    hil_types = frozenset({"HIL_SENSOR"})

    def validate(self, sc: RocketScenario) -> None:
        validate(sc)

    def actuators(self, sc: RocketScenario) -> tuple[Actuator, ...]:
        lim = sc.fins.max_deflection_rad
        return tuple(Actuator(f"fin{i + 1}", "rad", lim) for i in range(sc.fins.count))

    def plant(self, sc: RocketScenario):
        from ._rocket_plant import RocketPlant

        return RocketPlant(sc)

    def summary(self, sc, truth: list, control: list) -> dict[str, Any]:
        return flight_figures(truth)

    def study_metrics(self, sc, truth: list, control: list, law):
        return roll_study_metrics(truth, control)

    def panels(self, sc) -> tuple[Panel, ...]:
        deg = 180.0 / math.pi
        return (
            Panel("roll rate [rad/s]", (("roll rate (truth)", "truth", "roll_rate_rad_s", 1.0,
                                         "line"),
                                        ("reference", "control", "reference_rad_s", 1.0,
                                         "dash"))),
            Panel("fin [deg]", (("fin command", "control", "output_rad", deg, "step"),
                                ("fin position", "truth", "fin_pos_rad", deg, "line")),
                  limits=sc.fins.max_deflection_deg),
            Panel("altitude [m]", (("altitude", "truth", "altitude_m", 1.0, "line"),)),
            Panel("speed [m/s]", (("speed", "truth", "speed_m_s", 1.0, "line"),)),
            Panel("qbar [kPa]", (("qbar", "truth", "qbar_pa", 1e-3, "line"),)),
        )

    def hil_encode(self, sample: ImuSample, sc, encoder) -> bytes:
        accel, gyro, p_hpa, alt, temp, dp_hpa = imu_to_hil(sample, sc.sensors)
        return encoder.hil_sensor(sample.t_ns // 1000, accel, gyro, p_hpa, alt, temp, dp_hpa)

    def hil_decode(self, msg, sc, seq: int, t_ns: int) -> ImuSample | None:
        if msg.get_type() != "HIL_SENSOR":
            return None
        return hil_to_imu(msg, sc.sensors, seq, t_ns)


VEHICLE = RocketSpec()


def flight_figures(truth: list[VehicleTruth]) -> dict[str, Any]:
    """The flight's figures the thesis compares: roll rates, apogee, speed, qbar, burnout;
    and how far downrange the flight ended."""
    def nz(v):
        return 0.0 if not math.isfinite(v) else v

    rates = [abs(nz(t.roll_rate_rad_s)) for t in truth]
    apogee = max(truth, key=lambda t: nz(t.altitude_m))
    fastest = max(truth, key=lambda t: nz(t.speed_m_s))
    qmax = max(truth, key=lambda t: nz(t.qbar_pa))
    burnout = next((t for i, t in enumerate(truth)
                    if i and nz(t.thrust_n) == 0.0 and nz(truth[i - 1].thrust_n) > 0.0), None)
    return {
        "max_abs_roll_rate_rad_s": max(rates),
        "final_abs_roll_rate_rad_s": rates[-1],
        "apogee_m": apogee.altitude_m,
        "apogee_time_s": apogee.t_ns * 1e-9,
        "max_speed_m_s": fastest.speed_m_s,
        "max_speed_time_s": fastest.t_ns * 1e-9,
        "max_qbar_pa": qmax.qbar_pa,
        "max_qbar_time_s": qmax.t_ns * 1e-9,
        "burnout_s": burnout.t_ns * 1e-9 if burnout else None,
        # where the flight ended: with until = "landing", the landing point
        "final_downrange_m": truth[-1].downrange_m,
    }


# the thesis's controller study (``arc-sitl compare``): its figures of one flight
ROLL_METRICS = ("final_abs_roll_rate_rad_s", "steady_state_error_rad_s", "peak_abs_fin_deg",
                "rms_fin_deg", "saturated_fraction", "chatter", "peak_abs_roll_rate_rad_s",
                "rms_roll_rate_rad_s", "settling_time_s", "reverse_overshoot_pct")
SETTLE_BAND_RAD_S = 0.05


def roll_study_metrics(truth: list, control: list) -> tuple[dict[str, float], dict]:
    """The study's figures of one flight (``docs/thesis-study.md``), and the series behind
    them for the plot:

    - ``final_abs_roll_rate_rad_s``: |true roll rate| at the end of the flight;
    - ``steady_state_error_rad_s``: |mean of reference - true roll rate| over the last
      quarter of the flight;
    - ``peak_abs_fin_deg`` and ``rms_fin_deg``: of the fin command;
    - ``saturated_fraction``: of control steps whose command was limited;
    - ``chatter``: the fin command's total variation per second of flight [deg/s]. A smooth
      loop moves its fins a few deg/s; one that amplifies sensor noise, hundreds;
    - ``peak_abs_roll_rate_rad_s`` and ``rms_roll_rate_rad_s``: of the true roll rate's error
      from the reference, over the whole flight;
    - ``settling_time_s``: the last time the roll rate was more than ``SETTLE_BAND_RAD_S`` from
      the reference;
    - ``reverse_overshoot_pct``: the largest error of the opposite sign to the first excursion
      (the first beyond the band), in percent of the largest error of the first excursion's
      sign. Above 100 %, the loop overshoots the other way by more than it first let the roll
      go."""
    t_end = truth[-1].t_ns
    tail = [r for r in truth if r.t_ns >= 0.75 * t_end]
    ref = control[-1].reference_rad_s
    fins = [math.degrees(r.output_rad) for r in control]
    duration = (control[-1].t_ns - control[0].t_ns) * 1e-9 or 1.0
    err = [r.roll_rate_rad_s - ref for r in truth]
    times = [r.t_ns * 1e-9 for r in truth]
    outside = [t for t, e in zip(times, err, strict=True) if abs(e) > SETTLE_BAND_RAD_S]
    first = next((e for e in err if abs(e) > SETTLE_BAND_RAD_S), 0.0)
    same = max((e * math.copysign(1.0, first) for e in err), default=0.0)
    other = max((-e * math.copysign(1.0, first) for e in err), default=0.0)
    figures = {
        "final_abs_roll_rate_rad_s": abs(truth[-1].roll_rate_rad_s),
        "steady_state_error_rad_s": abs(sum(ref - r.roll_rate_rad_s for r in tail)
                                        / len(tail)),
        "peak_abs_fin_deg": max(abs(f) for f in fins),
        "rms_fin_deg": math.sqrt(sum(f * f for f in fins) / len(fins)),
        "saturated_fraction": sum(r.saturated for r in control) / len(control),
        "chatter": sum(abs(b - a) for a, b in zip(fins, fins[1:], strict=False)) / duration,
        "peak_abs_roll_rate_rad_s": max(abs(e) for e in err),
        "rms_roll_rate_rad_s": math.sqrt(sum(e * e for e in err) / len(err)),
        "settling_time_s": outside[-1] if outside else 0.0,
        "reverse_overshoot_pct": 100.0 * other / same if first and same > 0 else 0.0,
    }
    series = {"roll rate [rad/s]": (times, [r.roll_rate_rad_s for r in truth]),
              "fin command [deg]": ([r.t_ns * 1e-9 for r in control], fins)}
    return figures, series


# --- HIL: an IMU sample as HIL_SENSOR ----------------------------------------------------------


def imu_to_hil(sample: ImuSample, sensors: Sensors) -> tuple:
    """(accel [m/s^2], gyro [rad/s], both body FRD; pressure [hPa]; pressure altitude [m];
    temperature [degC]; pitot differential pressure [hPa]) of an IMU sample in its sensors'
    own axes and units."""
    gyro = to_body(sample.gyro, sensors.gyro.unit, sensors.gyro.axes)
    accel = to_body(sample.accel, sensors.accel.unit, sensors.accel.axes)
    alt = sample.baro_alt_m
    if math.isfinite(alt):
        t_k, p_pa, _, _ = isa(min(max(alt, -4000.0), 80_000.0))
    else:
        t_k, p_pa = math.nan, math.nan
    return accel, gyro, p_pa / 100.0, alt, t_k - 273.15, sample.diff_pressure_pa / 100.0


def hil_to_imu(msg, sensors: Sensors, seq: int, t_ns: int | None = None) -> ImuSample:
    """The inverse of ``imu_to_hil``: a HIL_SENSOR message back in the sensors' own axes and
    units, so the flight software's one conversion applies unchanged. Float32 on the wire: the
    values come back to about 7 digits. ``t_ns`` is the sample's time when the caller knows it
    better than ``time_usec`` says it (an IMU period that is not whole microseconds)."""
    gyro = from_body((msg.xgyro, msg.ygyro, msg.zgyro), sensors.gyro.unit, sensors.gyro.axes)
    accel = from_body((msg.xacc, msg.yacc, msg.zacc), sensors.accel.unit, sensors.accel.axes)
    t_ns = msg.time_usec * 1000 if t_ns is None else t_ns
    return ImuSample(seq=seq, t_ns=t_ns, gyro=gyro, accel=accel,
                     baro_alt_m=msg.pressure_alt, diff_pressure_pa=msg.diff_pressure * 100.0)


# --- validation --------------------------------------------------------------------------------


def validate(sc: RocketScenario) -> None:
    v = sc.vehicle
    check(sc, 0 < v.dry_mass_kg <= v.wet_mass_kg, "[vehicle] dry_mass_kg",
          "must be positive and not above wet_mass_kg")
    check(sc, v.outer_diameter_m > 0, "[vehicle] outer_diameter_m", "must be positive")
    check(sc, v.reference_area_m2 > 0, "[vehicle] reference_area_m2", "must be positive")
    check(sc, 0 < v.launch_angle_deg <= 90, "[vehicle] launch_angle_deg", "must be in (0, 90]")
    check(sc, sc.motor.burn_time_s > 0, "[motor] burn_time_s", "must be positive")
    check(sc, sc.motor.scale > 0, "[motor] scale", "must be positive")
    check(sc, sc.aero.drag_scale >= 0, "[aero] drag_scale", "must not be negative")
    check(sc, (sc.roll is None) != (sc.roll_tf is None), "[roll] / [roll_tf]",
          "give exactly one: the physics roll model or a transfer function")
    if sc.roll is not None:
        check(sc, sc.roll.fin_moment_sign in (-1, 1), "[roll] fin_moment_sign",
              "must be +1 or -1")
    if sc.roll_tf is not None:
        tf = sc.roll_tf
        check(sc, len(tf.den) >= 2 and tf.den[0] != 0.0, "[roll_tf] den",
              "must be of order 1 or more, leading coefficient non-zero")
        check(sc, len(tf.den) <= 5, "[roll_tf] den", "order at most 4")
        check(sc, len(tf.num) < len(tf.den), "[roll_tf] num",
              "must be of lower order than den (strictly proper)")
        check(sc, tf.input_unit_deg > 0, "[roll_tf] input_unit_deg", "must be positive")
    fc = sc.fixed_condition
    if fc is not None:
        check(sc, sc.roll is not None, "[fixed_condition]", "needs the physics roll model [roll]")
        check(sc, fc.mass_kg > 0 and fc.speed_m_s > 0 and fc.qbar_pa > 0, "[fixed_condition]",
              "mass_kg, speed_m_s and qbar_pa must be positive")
    a = sc.atmosphere
    check(sc, a.model in ("isa", "exponential"), "[atmosphere] model",
          f"must be 'isa' or 'exponential', got {a.model!r}")
    check(sc, a.rho0_kg_m3 > 0 and a.scale_height_m > 0 and a.speed_of_sound_m_s > 0,
          "[atmosphere]", "rho0_kg_m3, scale_height_m, speed_of_sound_m_s must be positive")
    imu_period = 1.0 / sc.timing.imu_rate_hz
    for name, unit_ok in (("gyro", RATE_UNITS), ("accel", ACCEL_UNITS)):
        m = getattr(sc.sensors, name)
        where = f"[sensors.{name}]"
        check(sc, m.unit in unit_ok, f"{where} unit", f"must be one of {unit_ok}, got {m.unit!r}")
        check(sc, len(m.axes) == 3 and all(x in AXES for x in m.axes)
              and len({x[1] for x in m.axes}) == 3, f"{where} axes",
              f"must name each of x, y, z once, with a sign, e.g. ['+x', '-z', '+y']; "
              f"got {list(m.axes)}")
        for f in ("noise_std", "resolution", "range", "delay_s"):
            check(sc, getattr(m, f) >= 0, f"{where} {f}", "must not be negative")
        check(sc, whole(m.delay_s / imu_period), f"{where} delay_s",
              f"must be a whole number of IMU periods ({imu_period:g} s)")
    b = sc.sensors.baro
    check(sc, whole(b.delay_s / imu_period), "[sensors.baro] delay_s",
          f"must be a whole number of IMU periods ({imu_period:g} s)")
    pt = sc.sensors.pitot
    check(sc, pt.noise_std_pa >= 0 and pt.resolution_pa >= 0, "[sensors.pitot]",
          "noise_std_pa and resolution_pa must not be negative")
    sv = sc.servo
    check(sc, sv.model in ("ideal", "ST3215"), "[servo] model",
          f"must be 'ideal' or 'ST3215', got {sv.model!r}")
    check(sc, sv.steps_per_turn > 0, "[servo] steps_per_turn", "must be positive")
    for f in ("max_rate_deg_s", "time_constant_s", "deadband_steps"):
        check(sc, getattr(sv, f) >= 0, f"[servo] {f}", "must not be negative")
    check(sc, sc.fins.max_deflection_deg > 0, "[fins] max_deflection_deg", "must be positive")
