"""Scenario files: one TOML file per flight, parsed into frozen dataclasses.

Every physical parameter lives in the scenario file with its unit in its name; nothing in the
plant or the flight software hard-codes a vehicle. The plant reads the vehicle sections, the
flight software reads ``[controller]`` and ``[timing]``; both get the same file from the
launcher, so they can never disagree about rates.

A malformed file raises ``ScenarioError`` whose message names the file and the field, e.g.
``vanguard.toml: [roll] fin_area_m2: expected a number, got 'big'``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from bridge.wire.units import ACCEL_UNITS, AXES, RATE_UNITS

BUILTIN_DIR = Path(str(resources.files("bridge") / "scenarios"))


class ScenarioError(ValueError):
    """A scenario that cannot be flown, with the file and field that make it so."""


@dataclass(frozen=True)
class Timing:
    physics_rate_hz: int  # fixed integration step of the plant
    imu_rate_hz: int  # IMU sample rate
    control_rate_hz: int  # flight software loop rate
    max_time_s: float  # hard stop whatever happens
    until: str  # "apogee" or "landing"
    answer_timeout_s: float  # lockstep: how long the plant waits for a fin command

    @property
    def physics_step_ns(self) -> int:
        return 1_000_000_000 // self.physics_rate_hz

    @property
    def imu_period_ns(self) -> int:
        return 1_000_000_000 // self.imu_rate_hz

    @property
    def control_period_ns(self) -> int:
        return 1_000_000_000 // self.control_rate_hz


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


# the fields that name data files beside the scenario: (section, field)
DATA_FILES = (("motor", "thrust_curve"), ("aero", "drag_table"))


@dataclass(frozen=True)
class Motor:
    thrust_curve: Path  # RASP .eng file, sea-level thrust
    burn_time_s: float  # mass falls linearly from wet to dry over this time
    nozzle_exit_area_m2: float  # for the back-pressure correction


@dataclass(frozen=True)
class Aero:
    drag_table: Path  # CSV: mach,cd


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
    gyro: InertialSensor = InertialSensor(unit="rad/s")
    accel: InertialSensor = InertialSensor(unit="m/s^2")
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


FAULT_KINDS = {
    "gyro": ("off", "stuck", "noise", "nan", "delay"),
    "imu": ("drop",),
    "servo": ("jam", "slow"),
}


@dataclass(frozen=True)
class Fault:
    """A fault injected at ``start_s`` for ``duration_s`` (0: to the end of the flight).
    ``value``: noise sigma [gyro unit] for gyro:noise, extra delay [s] for gyro:delay, rate
    factor for servo:slow; unused otherwise."""

    target: str
    kind: str
    start_s: float
    duration_s: float = 0.0
    value: float = 0.0

    @property
    def label(self) -> str:
        return f"{self.target}:{self.kind}"


@dataclass(frozen=True)
class ControllerConfig:
    preset: str  # name of a preset in flightsw.presets
    reference_rad_s: float  # roll-rate set point
    sign: int  # sign correction applied to the controller output (-1 on the thesis vehicles)
    max_deflection_deg: float  # output saturation
    gyro_unit: str = "rad/s"  # what the flight software believes its gyro reports
    gyro_roll_axis: str = "+x"  # the sensor axis (and sign) that reads the body roll rate
    stale_periods: int = 3  # failsafe after this many control periods without a gyro sample
    max_valid_rate_rad_s: float = 30.0  # failsafe on a reading beyond this
    output_rate_limit_deg_s: float = 0.0  # fin command slew limit; 0: none
    kp: float | None = None  # gains: the preset's unless given here
    ki: float | None = None
    kd: float | None = None
    tf: float | None = None
    # a gain schedule (all three lists, the same length, qbar increasing): Kp and Ki over the
    # pitot's dynamic pressure, in place of the preset's gains or schedule
    schedule_qbar_pa: list[float] = ()
    schedule_kp: list[float] = ()
    schedule_ki: list[float] = ()


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    source: Path
    timing: Timing
    vehicle: Vehicle
    motor: Motor
    aero: Aero
    fins: Fins
    controller: ControllerConfig
    roll: Roll | None = None  # exactly one of roll and roll_tf
    roll_tf: RollTransferFunction | None = None
    fixed_condition: FixedCondition | None = None
    atmosphere: Atmosphere = Atmosphere()
    sensors: Sensors = Sensors()
    servo: Servo = Servo()
    faults: tuple[Fault, ...] = ()


_SECTIONS: dict[str, type] = {
    "timing": Timing,
    "vehicle": Vehicle,
    "motor": Motor,
    "aero": Aero,
    "fins": Fins,
    "controller": ControllerConfig,
}
_OPTIONAL: dict[str, type] = {
    "roll": Roll,
    "roll_tf": RollTransferFunction,
    "fixed_condition": FixedCondition,
    "atmosphere": Atmosphere,
    "servo": Servo,
}


def builtin_names() -> list[str]:
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def resolve(name_or_path: str) -> Path:
    """A built-in scenario name (``vanguard``) or a path to a TOML file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ScenarioError(f"scenario file not found: {p}")
        return p
    candidate = BUILTIN_DIR / f"{name_or_path}.toml"
    if candidate.is_file():
        return candidate
    raise ScenarioError(
        f"unknown scenario '{name_or_path}' (built in: {', '.join(builtin_names())};"
        " or give a path to a .toml file)"
    )


def load(name_or_path: str) -> Scenario:
    path = resolve(name_or_path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path.name}: not valid TOML: {exc}") from None
    return parse(data, path)


def _convert(path: Path, section: str, name: str, typ: Any, raw: Any) -> Any:
    where = f"{path.name}: [{section}] {name}"
    if typ in ("float | None",):
        return _convert(path, section, name, float, raw)
    if typ in ("float", float):
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ScenarioError(f"{where}: expected a number, got {raw!r}")
        if not math.isfinite(raw):
            raise ScenarioError(f"{where}: must be finite, got {raw!r}")
        return float(raw)
    if typ in ("int", int):
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ScenarioError(f"{where}: expected a whole number, got {raw!r}")
        return raw
    if typ in ("str", str):
        if not isinstance(raw, str):
            raise ScenarioError(f"{where}: expected a string, got {raw!r}")
        return raw
    if typ in ("Path", Path):
        if not isinstance(raw, str):
            raise ScenarioError(f"{where}: expected a file name, got {raw!r}")
        p = (path.parent / raw).resolve()
        if not p.is_file():
            raise ScenarioError(f"{where}: file not found: {raw}")
        return p
    if typ in ("list[float]",):
        if not isinstance(raw, list) or not raw:
            raise ScenarioError(f"{where}: expected a list of numbers, got {raw!r}")
        return [_convert(path, section, f"{name}[{i}]", float, x) for i, x in enumerate(raw)]
    if typ in ("list[str]",):
        if not isinstance(raw, list) or not all(isinstance(x, str) for x in raw):
            raise ScenarioError(f"{where}: expected a list of strings, got {raw!r}")
        return list(raw)
    raise AssertionError(f"unhandled field type {typ!r}")


def _section(path: Path, data: dict[str, Any], section: str, cls: type,
             raw: Any = None) -> Any:
    raw = data.get(section) if raw is None else raw
    if raw is None:
        raise ScenarioError(f"{path.name}: missing section [{section}]")
    if not isinstance(raw, dict):
        raise ScenarioError(f"{path.name}: [{section}] must be a table")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ScenarioError(f"{path.name}: [{section}] unknown field '{unknown[0]}'")
    values = {}
    for f in fields(cls):
        if f.name not in raw:
            if f.default is MISSING:
                raise ScenarioError(f"{path.name}: [{section}] missing field '{f.name}'")
            continue
        values[f.name] = _convert(path, section, f.name, f.type, raw[f.name])
    return cls(**values)


def _sensors(path: Path, data: dict[str, Any]) -> Sensors:
    raw = data.get("sensors", {})
    if not isinstance(raw, dict):
        raise ScenarioError(f"{path.name}: [sensors] must be a table")
    unknown = sorted(set(raw) - {"seed", "gyro", "accel", "baro", "pitot"})
    if unknown:
        raise ScenarioError(f"{path.name}: [sensors] unknown field '{unknown[0]}'")
    out: dict[str, Any] = {}
    if "seed" in raw:
        out["seed"] = _convert(path, "sensors", "seed", int, raw["seed"])
    for name, cls, default_unit in (("gyro", InertialSensor, "rad/s"),
                                    ("accel", InertialSensor, "m/s^2"),
                                    ("baro", Barometer, None),
                                    ("pitot", Pitot, None)):
        if name in raw:
            sub = dict(raw[name]) if isinstance(raw[name], dict) else raw[name]
            if default_unit and isinstance(sub, dict):
                sub.setdefault("unit", default_unit)
            out[name] = _section(path, {}, f"sensors.{name}", cls, raw=sub)
    return Sensors(**out)


def _faults(path: Path, data: dict[str, Any]) -> tuple[Fault, ...]:
    raw = data.get("faults", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{path.name}: faults must be an array of tables ([[faults]])")
    return tuple(_section(path, {}, f"faults.{i}", Fault, raw=f) for i, f in enumerate(raw))


def _check(path: Path, cond: bool, field_name: str, why: str) -> None:
    if not cond:
        raise ScenarioError(f"{path.name}: {field_name}: {why}")


def parse(data: dict[str, Any], path: Path) -> Scenario:
    sections = {s: _section(path, data, s, cls) for s, cls in _SECTIONS.items()}
    for s, cls in _OPTIONAL.items():
        if s in data:
            sections[s] = _section(path, data, s, cls)
    sections["sensors"] = _sensors(path, data)
    sections["faults"] = _faults(path, data)
    for key in ("name", "description"):
        if not isinstance(data.get(key), str):
            raise ScenarioError(f"{path.name}: top-level field '{key}' must be a string")
    known_top = {"name", "description", "sensors", "faults", *_SECTIONS, *_OPTIONAL}
    unknown = sorted(set(data) - known_top)
    if unknown:
        raise ScenarioError(f"{path.name}: unknown top-level field '{unknown[0]}'")
    sc = Scenario(name=data["name"], description=data["description"], source=path, **sections)
    _validate(sc)
    return sc


def _validate(sc: Scenario) -> None:
    p, t, v = sc.source, sc.timing, sc.vehicle
    for name in ("physics_rate_hz", "imu_rate_hz", "control_rate_hz"):
        rate = getattr(t, name)
        _check(p, rate > 0 and 1_000_000_000 % rate == 0, f"[timing] {name}",
               f"must divide 1e9 ns evenly, got {rate}")
    _check(p, t.physics_rate_hz % t.imu_rate_hz == 0, "[timing] imu_rate_hz",
           "must divide physics_rate_hz")
    _check(p, t.imu_rate_hz <= 1000, "[timing] imu_rate_hz", "at most 1000 Hz")
    _check(p, t.imu_rate_hz % t.control_rate_hz == 0, "[timing] control_rate_hz",
           "must divide imu_rate_hz")
    _check(p, t.until in ("apogee", "landing"), "[timing] until",
           f"must be 'apogee' or 'landing', got {t.until!r}")
    _check(p, t.max_time_s > 0, "[timing] max_time_s", "must be positive")
    _check(p, t.answer_timeout_s > 0, "[timing] answer_timeout_s", "must be positive")
    _check(p, 0 < v.dry_mass_kg <= v.wet_mass_kg, "[vehicle] dry_mass_kg",
           "must be positive and not above wet_mass_kg")
    _check(p, v.outer_diameter_m > 0, "[vehicle] outer_diameter_m", "must be positive")
    _check(p, v.reference_area_m2 > 0, "[vehicle] reference_area_m2", "must be positive")
    _check(p, 0 < v.launch_angle_deg <= 90, "[vehicle] launch_angle_deg", "must be in (0, 90]")
    _check(p, sc.motor.burn_time_s > 0, "[motor] burn_time_s", "must be positive")
    _check(p, (sc.roll is None) != (sc.roll_tf is None), "[roll] / [roll_tf]",
           "give exactly one: the physics roll model or a transfer function")
    if sc.roll is not None:
        _check(p, sc.roll.fin_moment_sign in (-1, 1), "[roll] fin_moment_sign",
               "must be +1 or -1")
    if sc.roll_tf is not None:
        tf = sc.roll_tf
        _check(p, len(tf.den) >= 2 and tf.den[0] != 0.0, "[roll_tf] den",
               "must be of order 1 or more, leading coefficient non-zero")
        _check(p, len(tf.den) <= 5, "[roll_tf] den", "order at most 4")
        _check(p, len(tf.num) < len(tf.den), "[roll_tf] num",
               "must be of lower order than den (strictly proper)")
        _check(p, tf.input_unit_deg > 0, "[roll_tf] input_unit_deg", "must be positive")
    fc = sc.fixed_condition
    if fc is not None:
        _check(p, sc.roll is not None, "[fixed_condition]", "needs the physics roll model [roll]")
        _check(p, fc.mass_kg > 0 and fc.speed_m_s > 0 and fc.qbar_pa > 0, "[fixed_condition]",
               "mass_kg, speed_m_s and qbar_pa must be positive")
    a = sc.atmosphere
    _check(p, a.model in ("isa", "exponential"), "[atmosphere] model",
           f"must be 'isa' or 'exponential', got {a.model!r}")
    _check(p, a.rho0_kg_m3 > 0 and a.scale_height_m > 0 and a.speed_of_sound_m_s > 0,
           "[atmosphere]", "rho0_kg_m3, scale_height_m, speed_of_sound_m_s must be positive")
    imu_period = 1.0 / t.imu_rate_hz
    for name, unit_ok in (("gyro", RATE_UNITS), ("accel", ACCEL_UNITS)):
        m = getattr(sc.sensors, name)
        where = f"[sensors.{name}]"
        _check(p, m.unit in unit_ok, f"{where} unit", f"must be one of {unit_ok}, got {m.unit!r}")
        _check(p, len(m.axes) == 3 and all(x in AXES for x in m.axes)
               and len({x[1] for x in m.axes}) == 3, f"{where} axes",
               f"must name each of x, y, z once, with a sign, e.g. ['+x', '-z', '+y']; "
               f"got {list(m.axes)}")
        for f in ("noise_std", "resolution", "range", "delay_s"):
            _check(p, getattr(m, f) >= 0, f"{where} {f}", "must not be negative")
        _check(p, _whole(m.delay_s / imu_period), f"{where} delay_s",
               f"must be a whole number of IMU periods ({imu_period:g} s)")
    b = sc.sensors.baro
    _check(p, _whole(b.delay_s / imu_period), "[sensors.baro] delay_s",
           f"must be a whole number of IMU periods ({imu_period:g} s)")
    ct = sc.controller
    qs = list(ct.schedule_qbar_pa)
    if qs or ct.schedule_kp or ct.schedule_ki:
        _check(p, len(qs) >= 2 and len(ct.schedule_kp) == len(qs) == len(ct.schedule_ki),
               "[controller] schedule_qbar_pa", "schedule_qbar_pa, schedule_kp and schedule_ki "
               "must be given together, of the same length, two points or more")
        _check(p, qs[0] > 0 and all(b > a for a, b in zip(qs, qs[1:], strict=False)),
               "[controller] schedule_qbar_pa", "must be positive and increasing")
        _check(p, all(g >= 0 for g in (*ct.schedule_kp, *ct.schedule_ki)),
               "[controller] schedule_kp", "gains must not be negative (the sign is [controller] "
               "sign)")
    pt = sc.sensors.pitot
    _check(p, pt.noise_std_pa >= 0 and pt.resolution_pa >= 0, "[sensors.pitot]",
           "noise_std_pa and resolution_pa must not be negative")
    sv = sc.servo
    _check(p, sv.model in ("ideal", "ST3215"), "[servo] model",
           f"must be 'ideal' or 'ST3215', got {sv.model!r}")
    _check(p, sv.steps_per_turn > 0, "[servo] steps_per_turn", "must be positive")
    for f in ("max_rate_deg_s", "time_constant_s", "deadband_steps"):
        _check(p, getattr(sv, f) >= 0, f"[servo] {f}", "must not be negative")
    for i, fault in enumerate(sc.faults):
        kinds = FAULT_KINDS.get(fault.target)
        _check(p, kinds is not None, f"[[faults]] #{i + 1} target",
               f"must be one of {sorted(FAULT_KINDS)}, got {fault.target!r}")
        _check(p, fault.kind in kinds, f"[[faults]] #{i + 1} kind",
               f"{fault.target} faults are {kinds}, got {fault.kind!r}")
        _check(p, fault.start_s >= 0 and fault.duration_s >= 0, f"[[faults]] #{i + 1}",
               "start_s and duration_s must not be negative")
        _check_fault_value(p, f"[[faults]] #{i + 1} value", fault, imu_period)
    c = sc.controller
    _check(p, c.gyro_unit in RATE_UNITS, "[controller] gyro_unit",
           f"must be 'rad/s' or 'deg/s', got {c.gyro_unit!r}")
    _check(p, c.gyro_roll_axis in AXES, "[controller] gyro_roll_axis",
           f"must be one of {AXES}, got {c.gyro_roll_axis!r}")
    _check(p, c.stale_periods >= 1, "[controller] stale_periods", "must be at least 1")
    _check(p, c.max_valid_rate_rad_s > 0, "[controller] max_valid_rate_rad_s",
           "must be positive")
    _check(p, c.output_rate_limit_deg_s == 0 or c.output_rate_limit_deg_s >= 1,
           "[controller] output_rate_limit_deg_s",
           "must be 0 (none) or at least 1 deg/s (slower would freeze the fins where they are)")
    for g in ("kp", "ki", "kd", "tf"):
        v = getattr(c, g)
        _check(p, v is None or v >= 0, f"[controller] {g}", "must not be negative")
    _check(p, sc.controller.sign in (-1, 1), "[controller] sign", "must be +1 or -1")
    _check(p, sc.fins.max_deflection_deg > 0, "[fins] max_deflection_deg", "must be positive")
    _check(p, sc.controller.max_deflection_deg > 0, "[controller] max_deflection_deg",
           "must be positive")


def _check_fault_value(p: Path, where: str, f: Fault, imu_period: float) -> None:
    if f.label == "servo:slow":
        _check(p, 0 < f.value < 1, where, "servo:slow needs a speed factor between 0 and 1, "
               "e.g. servo:slow@8=0.2")
    elif f.label == "gyro:noise":
        _check(p, f.value > 0, where, "gyro:noise needs a sigma, e.g. gyro:noise@4+1=0.5")
    elif f.label == "gyro:delay":
        _check(p, f.value > 0 and _whole(f.value / imu_period), where,
               f"gyro:delay needs a delay that is a whole number of IMU periods "
               f"({imu_period:g} s), e.g. gyro:delay@5=0.05")


def _whole(x: float) -> bool:
    return abs(x - round(x)) < 1e-9


def with_overrides(sc: Scenario, faults: tuple[Fault, ...] = (), **timing: Any) -> Scenario:
    """A copy with some [timing] fields replaced and faults added (command-line overrides)."""
    new_timing = replace(sc.timing, **{k: v for k, v in timing.items() if v is not None})
    out = replace(sc, timing=new_timing, faults=sc.faults + tuple(faults))
    _validate(out)
    return out


def parse_fault(spec: str) -> Fault:
    """A fault from the command line: ``TARGET:KIND@START[+DURATION][=VALUE]``, times in
    seconds, e.g. ``gyro:stuck@5.0``, ``gyro:noise@4+1=0.5``, ``servo:slow@8=0.2``."""
    try:
        what, _, when = spec.partition("@")
        target, _, kind = what.partition(":")
        when, _, value = when.partition("=")
        start, _, duration = when.partition("+")
        fault = Fault(target=target.strip(), kind=kind.strip(), start_s=float(start),
                      duration_s=float(duration) if duration else 0.0,
                      value=float(value) if value else 0.0)
    except ValueError:
        raise ScenarioError(f"--fault {spec!r}: expected TARGET:KIND@START[+DURATION][=VALUE],"
                            " e.g. gyro:stuck@5.0") from None
    kinds = FAULT_KINDS.get(fault.target)
    if kinds is None or fault.kind not in kinds:
        known = ", ".join(f"{t}:{k}" for t, ks in FAULT_KINDS.items() for k in ks)
        raise ScenarioError(f"--fault {spec!r}: unknown fault (known: {known})")
    return fault
