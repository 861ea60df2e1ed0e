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
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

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
class ControllerConfig:
    preset: str  # name of a preset in flightsw.presets
    reference_rad_s: float  # roll-rate set point
    sign: int  # sign correction applied to the controller output (-1 on the thesis vehicles)
    max_deflection_deg: float  # output saturation


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    source: Path
    timing: Timing
    vehicle: Vehicle
    motor: Motor
    aero: Aero
    roll: Roll
    fins: Fins
    controller: ControllerConfig


_SECTIONS: dict[str, type] = {
    "timing": Timing,
    "vehicle": Vehicle,
    "motor": Motor,
    "aero": Aero,
    "roll": Roll,
    "fins": Fins,
    "controller": ControllerConfig,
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
    raise AssertionError(f"unhandled field type {typ!r}")


def _section(path: Path, data: dict[str, Any], section: str, cls: type) -> Any:
    raw = data.get(section)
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
            raise ScenarioError(f"{path.name}: [{section}] missing field '{f.name}'")
        values[f.name] = _convert(path, section, f.name, f.type, raw[f.name])
    return cls(**values)


def _check(path: Path, cond: bool, field_name: str, why: str) -> None:
    if not cond:
        raise ScenarioError(f"{path.name}: {field_name}: {why}")


def parse(data: dict[str, Any], path: Path) -> Scenario:
    sections = {s: _section(path, data, s, cls) for s, cls in _SECTIONS.items()}
    for key in ("name", "description"):
        if not isinstance(data.get(key), str):
            raise ScenarioError(f"{path.name}: top-level field '{key}' must be a string")
    known_top = {"name", "description", *_SECTIONS}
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
    _check(p, sc.roll.fin_moment_sign in (-1, 1), "[roll] fin_moment_sign", "must be +1 or -1")
    _check(p, sc.controller.sign in (-1, 1), "[controller] sign", "must be +1 or -1")
    _check(p, sc.fins.max_deflection_deg > 0, "[fins] max_deflection_deg", "must be positive")
    _check(p, sc.controller.max_deflection_deg > 0, "[controller] max_deflection_deg",
           "must be positive")


def with_overrides(sc: Scenario, **timing: Any) -> Scenario:
    """A copy with some [timing] fields replaced (command-line overrides)."""
    from dataclasses import replace

    new_timing = replace(sc.timing, **{k: v for k, v in timing.items() if v is not None})
    out = replace(sc, timing=new_timing)
    _validate(out)
    return out
