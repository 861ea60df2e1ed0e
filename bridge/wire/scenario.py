"""Scenario files: one TOML file per flight, parsed into frozen dataclasses.

Every physical parameter lives in the scenario file with its unit in its name; nothing in the
plant or the flight software hard-codes a vehicle. A file names its vehicle at the top
(``plant = "pendulum"``; a file that names none is the rocket of the thesis) and its control
law in ``[controller] law`` (default: the vehicle's). The vehicle's module declares the
sections it reads (``VehicleSpec.scenario``, a subclass of ``Scenario``), the law's module the
fields of ``[controller]`` (``LawSpec.controller``); this module only parses them, so a new
vehicle brings its own schema and changes nothing here. The common parts are ``[timing]``,
``[[faults]]``, ``name``, ``description`` and ``plant``.

All processes get the same file from the launcher, so they can never disagree about rates.
A malformed file raises ``ScenarioError`` whose message names the file and the field, e.g.
``vanguard.toml: [roll] fin_area_m2: expected a number, got 'big'``.

``--set PATH=VALUE`` overrides any value by its TOML path before parsing (``apply_sets``); the
flown file is written out with the overrides in it (``write``), so every process and the log
see the same scenario.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
from dataclasses import MISSING, dataclass, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import msgspec

from bridge.wire import plugins

BUILTIN_DIR = Path(str(resources.files("bridge") / "scenarios"))
DEFAULT_PLANT = "rocket"  # what a file that names no plant flies (every file before plug-ins)


class ScenarioError(ValueError):
    """A scenario that cannot be flown, with the file and field that make it so."""


@dataclass(frozen=True)
class Timing:
    physics_rate_hz: int  # fixed integration step of the plant
    imu_rate_hz: int  # sensor sample rate
    control_rate_hz: int  # flight software loop rate
    max_time_s: float  # hard stop whatever happens
    answer_timeout_s: float  # lockstep: how long the plant waits for a command
    until: str = ""  # end of flight, one of the vehicle's (``VehicleSpec.until``); "": its first

    @property
    def physics_step_ns(self) -> int:
        return 1_000_000_000 // self.physics_rate_hz

    @property
    def imu_period_ns(self) -> int:
        return 1_000_000_000 // self.imu_rate_hz

    @property
    def control_period_ns(self) -> int:
        return 1_000_000_000 // self.control_rate_hz


# Fault kinds by what they act on; a vehicle says which of its parts are which
# (``VehicleSpec.fault_targets``).
SENSOR_FAULTS = ("off", "stuck", "noise", "nan", "delay")
SAMPLE_FAULTS = ("drop",)
ACTUATOR_FAULTS = ("jam", "slow")
FAULT_KINDS_ANY = SENSOR_FAULTS + SAMPLE_FAULTS + ACTUATOR_FAULTS


@dataclass(frozen=True)
class Fault:
    """A fault injected at ``start_s`` for ``duration_s`` (0: to the end of the flight).
    ``value``: noise sigma [sensor unit] for noise, extra delay [s] for delay, rate factor for
    slow; unused otherwise."""

    target: str
    kind: str
    start_s: float
    duration_s: float = 0.0
    value: float = 0.0

    @property
    def label(self) -> str:
        return f"{self.target}:{self.kind}"


@dataclass(frozen=True)
class StudyRun:
    """``[[study]]``: one flight of the scenario's controller study (``arc-sitl compare``)."""

    label: str
    controller: str = ""  # a [controllers.NAME] or a preset; "": the default
    sets: list[str] = ()  # PATH=VALUE overrides of this flight, as --set takes them


@dataclass(frozen=True)
class Verdict:
    """``[verdict]``: when ``summary.json`` says a flight was not under control, and what to
    try then. A flight is not under control when its commands were at a limit for more than
    ``max_saturated_fraction`` of the control steps or ``max_saturated_run_s`` in one stretch,
    when an actuator bangs between its stops (a limit cycle: ``limit_cycle_swings`` swings
    from one stop to the other, each within ``limit_cycle_gap_s`` of the last), or when a
    truth field named in ``max_abs`` goes beyond its bound."""

    max_saturated_fraction: float = 0.2
    max_saturated_run_s: float = 2.0
    limit_cycle_swings: int = 4
    limit_cycle_gap_s: float = 1.0
    max_abs: dict[str, float] = dataclasses.field(default_factory=dict)  # truth field: bound
    advice: str = ""  # what to try, said with a verdict of not under control


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """The common part of every scenario; a vehicle's subclass adds its sections as fields
    (a field of a dataclass type is a table, ``X | None = None`` an optional one)."""

    name: str
    description: str
    source: Path
    plant: str = DEFAULT_PLANT
    timing: Timing
    controller: Any  # the law's own dataclass (``LawSpec.controller``)
    # more controllers the scenario can fly, by name (``[controllers.NAME]``, each a
    # [controller] section with its own law): ``arc-sitl run --controller NAME``, ``compare``
    controllers: dict[str, Any] = dataclasses.field(default_factory=dict)
    faults: tuple[Fault, ...] = ()
    study: tuple[StudyRun, ...] = ()  # the flights ``arc-sitl compare`` flies
    verdict: Verdict = Verdict()  # when a flight was not under control

    @property
    def vehicle_spec(self):
        """The vehicle's declarations (``bridge.wire.vehicle.VehicleSpec``)."""
        return plugins.vehicle(self.plant)

    @property
    def law_spec(self):
        """The default controller's law's declarations (``bridge.wire.vehicle.LawSpec``)."""
        return plugins.law(self.controller.law)

    def law_for(self, controller: str | None = None):
        """The law a flight flies with ``--controller controller``: that of
        ``[controllers.<controller>]`` when there is one, else the default's (whose presets
        the name then is)."""
        section = self.controllers.get(controller, self.controller) if controller \
            else self.controller
        return plugins.law(section.law)

    def data_files(self) -> list[Path]:
        """The files beside the scenario that it names (thrust curves, tables), in order."""
        return [v for v in _walk_values(self) if isinstance(v, Path) and v != self.source]


BASE_FIELDS = frozenset(f.name for f in fields(Scenario))
TOP_LEVEL = ("name", "description", "plant")


def _walk_values(obj) -> list:
    out = []
    for f in fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out += _walk_values(v)
        elif isinstance(v, tuple | list):
            for x in v:
                out += _walk_values(x) if dataclasses.is_dataclass(x) else [x]
        else:
            out.append(v)
    return out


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


def read(name_or_path: str) -> tuple[Path, dict[str, Any]]:
    """The file a name stands for and its TOML, unparsed."""
    path = resolve(name_or_path)
    try:
        with path.open("rb") as fh:
            return path, tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path.name}: not valid TOML: {exc}") from None


def load(name_or_path: str, sets: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Read, override (``sets``: ``PATH=VALUE`` items, see ``apply_sets``), parse, validate."""
    path, data = read(name_or_path)
    if sets:
        data = apply_sets(data, sets, path)
    return parse(data, path)


# --- field conversion ------------------------------------------------------------------------

def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_optional(typ: Any) -> tuple[bool, Any]:
    if isinstance(typ, types.UnionType) or typing.get_origin(typ) is typing.Union:
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(typ)) == 2:
            return True, args[0]
    return False, typ


def convert(path: Path, where: str, typ: Any, raw: Any) -> Any:
    """``raw`` (as TOML gave it) as a value of ``typ``; ``where`` names it in an error, e.g.
    ``[roll] fin_area_m2``. Handles numbers, strings, booleans, file names (relative to the
    scenario), lists and lists of lists, nested tables (dataclasses) and ``X | None``."""
    err = f"{path.name}: {where}"
    optional, typ = _is_optional(typ)
    if typ is float:
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ScenarioError(f"{err}: expected a number, got {raw!r}")
        if not math.isfinite(raw):
            raise ScenarioError(f"{err}: must be finite, got {raw!r}")
        return float(raw)
    if typ is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ScenarioError(f"{err}: expected a whole number, got {raw!r}")
        return raw
    if typ is bool:
        if not isinstance(raw, bool):
            raise ScenarioError(f"{err}: expected true or false, got {raw!r}")
        return raw
    if typ is str:
        if not isinstance(raw, str):
            raise ScenarioError(f"{err}: expected a string, got {raw!r}")
        return raw
    if typ is Path:
        if not isinstance(raw, str):
            raise ScenarioError(f"{err}: expected a file name, got {raw!r}")
        p = (path.parent / raw).resolve()
        if not p.is_file():
            raise ScenarioError(f"{err}: file not found: {raw}")
        return p
    origin = typing.get_origin(typ)
    if origin is dict:
        _, item = typing.get_args(typ)
        if not isinstance(raw, dict):
            raise ScenarioError(f"{err}: expected a table, got {raw!r}")
        return {k: convert(path, f"{where}.{k}", item, v) for k, v in raw.items()}
    if origin in (list, tuple):
        args = typing.get_args(typ)
        item = args[0] if args else Any
        if not isinstance(raw, list) or (not raw and origin is list):
            what = {float: "numbers", str: "strings"}.get(item, "values")
            raise ScenarioError(f"{err}: expected a list of {what}, got {raw!r}")
        if item is str and not all(isinstance(x, str) for x in raw):
            raise ScenarioError(f"{err}: expected a list of strings, got {raw!r}")
        out = [convert(path, f"{where}[{i}]", item, x) for i, x in enumerate(raw)]
        return out if origin is list else tuple(out)
    if dataclasses.is_dataclass(typ):
        return parse_table(path, where, typ, raw)
    if typ is Any:
        return raw
    raise AssertionError(f"unhandled field type {typ!r}")


def parse_table(path: Path, section: str, cls: type, raw: Any) -> Any:
    """One table as a ``cls`` (a dataclass): every field converted, unknown fields refused,
    a missing field without a default named. ``section`` is its dotted TOML path."""
    if not isinstance(raw, dict):
        raise ScenarioError(f"{path.name}: [{section}] must be a table")
    hints = _hints(cls)
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ScenarioError(f"{path.name}: [{section}] unknown field '{unknown[0]}'")
    values = {}
    for f in fields(cls):
        if not f.init:
            continue
        if f.name not in raw:
            if f.default is MISSING and f.default_factory is MISSING:
                raise ScenarioError(f"{path.name}: [{section}] missing field '{f.name}'")
            continue
        typ = hints[f.name]
        _, inner = _is_optional(typ)
        if dataclasses.is_dataclass(inner):
            values[f.name] = parse_table(path, f"{section}.{f.name}", inner, raw[f.name])
        else:
            values[f.name] = convert(path, f"[{section}] {f.name}", typ, raw[f.name])
    return cls(**values)


# --- the whole file --------------------------------------------------------------------------

def _faults(path: Path, raw: Any) -> tuple[Fault, ...]:
    if not isinstance(raw, list):
        raise ScenarioError(f"{path.name}: faults must be an array of tables ([[faults]])")
    return tuple(parse_table(path, f"faults.{i}", Fault, f) for i, f in enumerate(raw))


def parse(data: dict[str, Any], path: Path) -> Scenario:
    for key in ("name", "description"):
        if not isinstance(data.get(key), str):
            raise ScenarioError(f"{path.name}: top-level field '{key}' must be a string")
    plant = data.get("plant", DEFAULT_PLANT)
    if not isinstance(plant, str):
        raise ScenarioError(f"{path.name}: top-level field 'plant' must be a string")
    try:
        spec = plugins.vehicle(plant)
    except plugins.PluginError as exc:
        raise ScenarioError(f"{path.name}: plant: {exc}") from None
    cls = spec.scenario
    hints = _hints(cls)
    sections: dict[str, Any] = {}
    for f in fields(cls):
        if f.name in BASE_FIELDS and f.name not in ("timing", "controller", "controllers",
                                                     "study", "verdict"):
            continue
        raw = data.get(f.name)
        if raw is None:
            if f.default is MISSING and f.default_factory is MISSING:
                raise ScenarioError(f"{path.name}: missing section [{f.name}]")
            continue
        if f.name == "controller":
            sections[f.name] = _controller(path, spec, raw)
            continue
        if f.name == "controllers":
            if not isinstance(raw, dict):
                raise ScenarioError(f"{path.name}: [controllers] must be a table of "
                                    "[controllers.NAME] tables")
            sections[f.name] = {k: _controller(path, spec, v, f"controllers.{k}")
                                for k, v in raw.items()}
            continue
        _, inner = _is_optional(hints[f.name])
        if typing.get_origin(inner) is tuple:  # an array of tables
            item = typing.get_args(inner)[0]
            if not isinstance(raw, list):
                raise ScenarioError(f"{path.name}: {f.name} must be an array of tables "
                                    f"([[{f.name}]])")
            sections[f.name] = tuple(parse_table(path, f"{f.name}.{i}", item, x)
                                     for i, x in enumerate(raw))
        else:
            sections[f.name] = parse_table(path, f.name, inner, raw)
    sections["faults"] = _faults(path, data.get("faults", []))
    known_top = {*TOP_LEVEL, "faults", *(f.name for f in fields(cls))} - {"source"}
    unknown = sorted(set(data) - known_top)
    if unknown:
        raise ScenarioError(f"{path.name}: unknown top-level field '{unknown[0]}'")
    sc = cls(name=data["name"], description=data["description"], source=path, plant=plant,
             **sections)
    validate(sc)
    return sc


def _controller(path: Path, spec, raw: Any, section: str = "controller"):
    if not isinstance(raw, dict):
        raise ScenarioError(f"{path.name}: [{section}] must be a table")
    name = raw.get("law", spec.default_law)
    if not isinstance(name, str):
        raise ScenarioError(f"{path.name}: [{section}] law: expected a string, got {name!r}")
    try:
        law = plugins.law(name)
    except plugins.PluginError as exc:
        raise ScenarioError(f"{path.name}: [{section}] law: {exc}") from None
    if law.vehicles and spec.kind not in law.vehicles:
        raise ScenarioError(f"{path.name}: [{section}] law: '{name}' flies "
                            f"{', '.join(law.vehicles)}, not {spec.kind}")
    return parse_table(path, section, law.controller, dict(raw, law=name))


def check(sc: Scenario, cond: bool, field_name: str, why: str) -> None:
    """Raise the ScenarioError of a failed rule: ``file: field: why``."""
    if not cond:
        raise ScenarioError(f"{sc.source.name}: {field_name}: {why}")


def validate(sc: Scenario) -> None:
    """The rules no field's type can say: the common ones here, then the vehicle's and the
    law's (``VehicleSpec.validate``, ``LawSpec.validate``)."""
    t, spec = sc.timing, sc.vehicle_spec
    for name in ("physics_rate_hz", "imu_rate_hz", "control_rate_hz"):
        rate = getattr(t, name)
        check(sc, rate > 0 and 1_000_000_000 % rate == 0, f"[timing] {name}",
              f"must divide 1e9 ns evenly, got {rate}")
    check(sc, t.physics_rate_hz % t.imu_rate_hz == 0, "[timing] imu_rate_hz",
          "must divide physics_rate_hz")
    check(sc, t.imu_rate_hz <= 1000, "[timing] imu_rate_hz", "at most 1000 Hz")
    check(sc, t.imu_rate_hz % t.control_rate_hz == 0, "[timing] control_rate_hz",
          "must divide imu_rate_hz")
    ends = spec.until
    check(sc, t.until in ends or t.until == "", "[timing] until",
          "must be " + " or ".join(f"'{u}'" for u in ends) + f", got {t.until!r}")
    check(sc, t.max_time_s > 0, "[timing] max_time_s", "must be positive")
    check(sc, t.answer_timeout_s > 0, "[timing] answer_timeout_s", "must be positive")
    imu_period = 1.0 / t.imu_rate_hz
    targets = spec.fault_targets
    for i, fault in enumerate(sc.faults):
        kinds = targets.get(fault.target)
        check(sc, kinds is not None, f"[[faults]] #{i + 1} target",
              f"must be one of {sorted(targets)}, got {fault.target!r}")
        check(sc, fault.kind in kinds, f"[[faults]] #{i + 1} kind",
              f"{fault.target} faults are {kinds}, got {fault.kind!r}")
        check(sc, fault.start_s >= 0 and fault.duration_s >= 0, f"[[faults]] #{i + 1}",
              "start_s and duration_s must not be negative")
        _check_fault_value(sc, f"[[faults]] #{i + 1} value", fault, imu_period)
    v = sc.verdict
    check(sc, 0.0 <= v.max_saturated_fraction <= 1.0, "[verdict] max_saturated_fraction",
          "must be a fraction, 0 to 1")
    check(sc, v.max_saturated_run_s > 0, "[verdict] max_saturated_run_s", "must be positive")
    check(sc, v.limit_cycle_swings >= 2, "[verdict] limit_cycle_swings", "at least 2")
    check(sc, v.limit_cycle_gap_s > 0, "[verdict] limit_cycle_gap_s", "must be positive")
    truth = [f.name for f in msgspec.structs.fields(spec.truth)]
    for name, bound in v.max_abs.items():
        check(sc, name in truth, f"[verdict] max_abs.{name}",
              f"not a field of {spec.kind}'s truth ({', '.join(truth[2:])})")
        check(sc, bound > 0, f"[verdict] max_abs.{name}", "must be positive")
    spec.validate(sc)
    for where, section in (("[controller]", sc.controller),
                           *((f"[controllers.{k}]", v) for k, v in sc.controllers.items())):
        plugins.law(section.law).validate(sc, section, where)


def _check_fault_value(sc: Scenario, where: str, f: Fault, imu_period: float) -> None:
    if f.kind == "slow":
        check(sc, 0 < f.value < 1, where, f"{f.label} needs a speed factor between 0 and 1, "
              f"e.g. {f.target}:slow@8=0.2")
    elif f.kind == "noise":
        check(sc, f.value > 0, where, f"{f.label} needs a sigma, e.g. {f.target}:noise@4+1=0.5")
    elif f.kind == "delay":
        check(sc, f.value > 0 and whole(f.value / imu_period), where,
              f"{f.label} needs a delay that is a whole number of IMU periods "
              f"({imu_period:g} s), e.g. {f.target}:delay@5=0.05")


def whole(x: float) -> bool:
    return abs(x - round(x)) < 1e-9


def with_overrides(sc: Scenario, faults: tuple[Fault, ...] = (), **timing: Any) -> Scenario:
    """A copy with some [timing] fields replaced and faults added (command-line overrides)."""
    new_timing = replace(sc.timing, **{k: v for k, v in timing.items() if v is not None})
    out = replace(sc, timing=new_timing, faults=sc.faults + tuple(faults))
    validate(out)
    return out


def until(sc: Scenario) -> str:
    """The end condition the flight runs to: ``[timing] until``, or the vehicle's first."""
    return sc.timing.until or sc.vehicle_spec.until[0]


def parse_fault(spec: str) -> Fault:
    """A fault from the command line: ``TARGET:KIND@START[+DURATION][=VALUE]``, times in
    seconds, e.g. ``gyro:stuck@5.0``, ``gyro:noise@4+1=0.5``, ``servo:slow@8=0.2``. Which
    targets a vehicle has is checked with its scenario (``with_overrides``)."""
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
    if not fault.target or fault.kind not in FAULT_KINDS_ANY:
        raise ScenarioError(f"--fault {spec!r}: unknown fault (kinds: "
                            f"{', '.join(FAULT_KINDS_ANY)})")
    return fault


# --- --set PATH=VALUE ------------------------------------------------------------------------

def parse_value(text: str) -> Any:
    """A ``--set`` value as TOML (``3``, ``-0.1``, ``true``, ``[1, 2]``, ``"x"``); a bare word
    that is not TOML is taken as a string (``--set controller.preset=pi-ksp``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_sets(data: dict[str, Any], sets, path: Path) -> dict[str, Any]:
    """The TOML ``data`` with each ``PATH=VALUE`` of ``sets`` applied, after checking that
    PATH names a field the scenario's schema has (for the plant the file names after the
    overrides, and the law its ``[controller]`` names). Errors name the item."""
    out = json.loads(json.dumps(data))  # a deep copy of plain TOML values
    items = []
    for item in sets:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or any(not p for p in key.split(".")):
            raise ScenarioError(f"--set {item!r}: expected PATH=VALUE, e.g. "
                                "initial.theta_rad=-0.1")
        items.append((item, key.split("."), parse_value(text.strip())))
    for _item, parts, value in items:  # plant and law first: they decide the schema
        if parts in (["plant"], ["controller", "law"]):
            _put(out, parts, value)
    for item, parts, value in items:
        if parts in (["plant"], ["controller", "law"]):
            continue
        where = _schema_of(out, parts, path)
        if where:
            raise ScenarioError(f"--set {item!r}: {where}")
        _put(out, parts, value)
    try:
        parse(out, path)
    except ScenarioError as exc:
        names = ", ".join(repr(i) for i, _, _ in items)
        raise ScenarioError(f"--set {names}: {exc}") from None
    return out


def _put(data: dict, parts: list[str], value: Any) -> None:
    node = data
    for p in parts[:-1]:
        nxt = node.get(p)
        if not isinstance(nxt, dict):
            nxt = node[p] = {}
        node = nxt
    node[parts[-1]] = value


def _schema_of(data: dict, parts: list[str], path: Path) -> str:
    """"" when ``parts`` names a field of the scenario's schema, else why not."""
    if parts[0] in ("name", "description") and len(parts) == 1:
        return ""
    try:
        spec = plugins.vehicle(data.get("plant", DEFAULT_PLANT))
        if parts[0] == "controller":
            law_name = data.get("controller", {}).get("law", spec.default_law)
            cls, rest, prefix = plugins.law(law_name).controller, parts[1:], ["controller"]
        elif parts[0] == "controllers" and len(parts) >= 3:
            table = data.get("controllers", {}).get(parts[1])
            if not isinstance(table, dict):
                return f"no [controllers.{parts[1]}] in the scenario"
            law_name = table.get("law", spec.default_law)
            cls, rest, prefix = plugins.law(law_name).controller, parts[2:], parts[:2]
        else:
            cls, rest, prefix = spec.scenario, parts, []
    except plugins.PluginError as exc:
        return str(exc)
    for i, p in enumerate(rest):
        names = {f.name for f in fields(cls)}
        if cls is spec.scenario:
            names -= {"source", "controller", "controllers"}
        if p not in names:
            where = "the scenario" if not prefix and i == 0 else \
                f"[{'.'.join(prefix + rest[:i])}]"
            return f"no field '{p}' in {where} (known: {', '.join(sorted(names))})"
        _, typ = _is_optional(_hints(cls)[p])
        if i == len(rest) - 1:
            return ""
        if not dataclasses.is_dataclass(typ):
            return f"'{'.'.join(prefix + rest[:i + 1])}' is a value, not a table"
        cls = typ
    return ""


# --- writing a scenario ----------------------------------------------------------------------

def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(data: dict) -> str:
    """TOML text of nested tables of scalars and lists (what scenario files hold)."""
    return _toml_body(data, "").lstrip("\n") + "\n"


def _toml_body(data: dict, prefix: str) -> str:
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items()
             if not isinstance(v, dict) and not _is_table_array(v)]
    for k, v in data.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            lines += [f"\n[{name}]", _toml_body(v, f"{name}.")]
        elif _is_table_array(v):
            for item in v:
                lines += [f"\n[[{name}]]", _toml_body(item, f"{name}.")]
    return "\n".join(ln for ln in lines if ln)


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def write(data: dict[str, Any], source: Path, dest: Path) -> Path:
    """Write the scenario ``data`` (read from ``source``) as ``dest``, the data files it names
    copied beside it, so ``dest`` stands on its own; returns ``dest``."""
    import shutil

    dest.parent.mkdir(parents=True, exist_ok=True)
    sc = parse(data, source)
    for f in sc.data_files():
        target = dest.parent / f.name
        if f.resolve() != target.resolve():
            shutil.copyfile(f, target)
    out = json.loads(json.dumps(data))
    _relative_data_files(out, sc)
    dest.write_text(to_toml(out))
    parse(tomllib.loads(dest.read_text()), dest)  # what was written must load
    return dest


def _relative_data_files(data: dict, obj) -> None:
    """Point the data-file fields of ``data`` (the TOML of the parsed ``obj``) at the copies
    beside the written file."""
    for f in fields(obj):
        v = getattr(obj, f.name)
        if f.name == "source" or f.name not in data:
            continue
        if isinstance(v, Path):
            data[f.name] = v.name
        elif dataclasses.is_dataclass(v) and isinstance(data[f.name], dict):
            _relative_data_files(data[f.name], v)
