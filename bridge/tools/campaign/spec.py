"""The campaign file: which scenario, which controllers, how many flights, what is dispersed
and what a flight must meet; and the values each flight draws.

    scenario = "vanguard"                       # a built-in name, or a file beside this one
    controllers = ["pi-vanguard-scheduled", "pi-vanguard"]
    flights = 500
    seed = 7
    until = "apogee"                            # optional: [timing] until for every flight

    [overrides]                                 # optional: fixed values for every flight
    "timing.max_time_s" = 60.0

    [dispersions]                               # a scenario value by its TOML path
    "roll.misalignment" = { normal = [1e-5, 3e-6] }     # mean, sigma
    "vehicle.dry_mass_kg" = { uniform = [4.9, 5.1] }    # low, high
    "sensors.seed" = { integers = [1, 1000] }           # low, high, both included

    [criteria]                                  # summary fields; a flight passes when all hold
    max_abs_roll_rate_rad_s = "< 1.0"

Flight i's values come from the campaign's seed and i alone: its own seed is drawn from
``SeedSequence(seed, spawn_key=(i,))``, and each dispersed value from the flight's seed and
the value's path, so a flight is the same on any cluster, in any order, and adding a
dispersion leaves the others' values as they were. Every controller flies the same flights.

Every value reaches the scenario as a ``--set PATH=VALUE`` item (``scenario.load``), so it is
checked against the scenario's schema like one; ``check`` tries each before any flight.
"""

from __future__ import annotations

import dataclasses
import json
import math
import operator
import re
import tomllib
import zlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

BUILTIN_DIR = Path(str(resources.files("bridge") / "campaigns"))
DISTRIBUTIONS = {"normal": "mean, sigma", "uniform": "low, high",
                 "integers": "low, high (both included)"}
OPERATORS = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge}
CRITERION = re.compile(r"^\s*(<=|>=|<|>)\s*(\S+)\s*$")
TOP_LEVEL = {"scenario", "controllers", "flights", "seed", "until", "overrides", "dispersions",
             "criteria", "description"}


class CampaignError(ValueError):
    """A campaign that cannot be flown; the message names the file and the entry."""


@dataclass(frozen=True)
class Dispersion:
    path: str  # TOML path of the scenario value
    kind: str  # a key of DISTRIBUTIONS
    params: tuple[float, ...]

    def draw(self, flight_seed: int) -> float | int:
        """This value for the flight whose seed is ``flight_seed``: its own stream, keyed by
        the path, so it does not depend on the other dispersions."""
        rng = np.random.default_rng(np.random.SeedSequence(
            flight_seed, spawn_key=(zlib.crc32(self.path.encode()),)))
        a, b = self.params
        if self.kind == "normal":
            return float(rng.normal(a, b))
        if self.kind == "uniform":
            return float(rng.uniform(a, b))
        return int(rng.integers(int(a), int(b), endpoint=True))

    @property
    def typical(self) -> float | int:
        """A value the distribution gives, to check the path with before any flight."""
        a, b = self.params
        if self.kind == "integers":
            return int(a)
        return float(a) if self.kind == "normal" else (a + b) / 2.0


@dataclass(frozen=True)
class Criterion:
    metric: str  # a summary field
    op: str  # a key of OPERATORS
    limit: float

    @property
    def text(self) -> str:
        return f"{self.metric} {self.op} {self.limit:g}"

    @property
    def column(self) -> str:
        return f"pass_{self.metric}"

    def holds(self, value: float | None) -> bool:
        """A missing or NaN value fails."""
        return value is not None and not math.isnan(value) and OPERATORS[self.op](value,
                                                                                  self.limit)

    def badness(self, value: float) -> float:
        """Larger is worse: the value itself for an upper limit, its negative for a lower."""
        return value if self.op in ("<", "<=") else -value


@dataclass(frozen=True)
class Campaign:
    source: Path  # the campaign file
    scenario: str  # a built-in scenario name or a path
    controllers: tuple[str, ...]
    flights: int
    seed: int
    until: str | None
    overrides: tuple[tuple[str, Any], ...]
    dispersions: tuple[Dispersion, ...]
    criteria: tuple[Criterion, ...]
    description: str = ""

    def flight_seed(self, i: int) -> int:
        return int(np.random.SeedSequence(self.seed, spawn_key=(i,)).generate_state(1)[0])

    def values(self, i: int) -> dict[str, float | int]:
        """Flight i's dispersed values, by path."""
        s = self.flight_seed(i)
        return {d.path: d.draw(s) for d in self.dispersions}

    def fixed_sets(self) -> list[str]:
        """What every flight sets: the overrides, and ``until``."""
        out = [f"{path}={_toml(v)}" for path, v in self.overrides]
        if self.until:
            out.append(f"timing.until={self.until}")
        return out

    def fingerprint_data(self) -> dict:
        """What decides a flight's results (the flight count does not: a campaign can grow)."""
        d = dataclasses.asdict(self)
        d.pop("flights"), d.pop("source"), d.pop("description")
        d["scenario"] = Path(self.scenario).name  # its contents count, not where it lies
        return json.loads(json.dumps(d, default=str))


def _toml(v: Any) -> str:
    from bridge.wire.scenario import _toml_value

    return _toml_value(v)


def resolve(name_or_path: str) -> Path:
    """A campaign file, or the name of a built-in one (``bridge/campaigns/NAME.toml``)."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    builtin = BUILTIN_DIR / f"{name_or_path}.toml"
    if p.suffix != ".toml" and builtin.is_file():
        return builtin
    names = ", ".join(sorted(f.stem for f in BUILTIN_DIR.glob("*.toml")))
    raise CampaignError(f"campaign file not found: {name_or_path} (built in: {names})")


def load(name_or_path: str, flights: int | None = None, until: str | None = None) -> Campaign:
    """Parse a campaign file; ``flights`` and ``until`` override its own. Errors name the
    file and the entry. What needs the scenario is checked by ``check``."""
    path = resolve(name_or_path)
    where = path.name
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{where}: not valid TOML: {exc}") from None
    unknown = sorted(set(raw) - TOP_LEVEL)
    if unknown:
        raise CampaignError(f"{where}: unknown entry '{unknown[0]}' (known: "
                            f"{', '.join(sorted(TOP_LEVEL))})")
    scenario = raw.get("scenario")
    if not isinstance(scenario, str) or not scenario:
        raise CampaignError(f"{where}: scenario: expected a scenario name or file")
    beside = path.parent / scenario
    if scenario.endswith(".toml") or beside.is_file():
        scenario = str(beside if not Path(scenario).is_absolute() else Path(scenario))
    controllers = raw.get("controllers")
    if (not isinstance(controllers, list) or not controllers
            or not all(isinstance(x, str) and x for x in controllers)):
        raise CampaignError(f"{where}: controllers: expected a list of controller names, "
                            f"got {controllers!r}")
    if len(set(controllers)) != len(controllers):
        raise CampaignError(f"{where}: controllers: a controller is named twice")
    n = raw.get("flights") if flights is None else flights
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise CampaignError(f"{where}: flights: expected a whole number of at least 1, "
                            f"got {n!r}")
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise CampaignError(f"{where}: seed: expected a whole number of at least 0, "
                            f"got {seed!r}")
    until = raw.get("until") if until is None else until
    if until is not None and (not isinstance(until, str) or not until):
        raise CampaignError(f"{where}: until: expected an end of flight, e.g. 'apogee'")
    overrides = _table(where, raw, "overrides")
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise CampaignError(f"{where}: description: expected a string")
    return Campaign(
        source=path, scenario=scenario, controllers=tuple(controllers), flights=n, seed=seed,
        until=until, overrides=tuple(overrides.items()),
        dispersions=tuple(_dispersion(where, k, v)
                          for k, v in _table(where, raw, "dispersions").items()),
        criteria=tuple(_criterion(where, k, v)
                       for k, v in _table(where, raw, "criteria").items()),
        description=description)


def _table(where: str, raw: dict, name: str) -> dict:
    t = raw.get(name, {})
    if not isinstance(t, dict):
        raise CampaignError(f"{where}: [{name}] must be a table")
    return t


def _dispersion(where: str, path: str, spec: Any) -> Dispersion:
    at = f"{where}: [dispersions] {path!r}"
    kinds = ", ".join(f"{k} = [{v}]" for k, v in DISTRIBUTIONS.items())
    if not isinstance(spec, dict) or len(spec) != 1:
        raise CampaignError(f"{at}: expected one distribution, e.g. {{ normal = [1.0, 0.1] }} "
                            f"({kinds})")
    (kind, params), = spec.items()
    if kind not in DISTRIBUTIONS:
        raise CampaignError(f"{at}: unknown distribution '{kind}' ({kinds})")
    if (not isinstance(params, list) or len(params) != 2
            or not all(isinstance(x, int | float) and not isinstance(x, bool)
                       and math.isfinite(x) for x in params)):
        raise CampaignError(f"{at}: {kind} takes two finite numbers: {DISTRIBUTIONS[kind]}; "
                            f"got {params!r}")
    a, b = params
    if kind == "normal" and b < 0:
        raise CampaignError(f"{at}: normal: sigma must not be negative, got {b!r}")
    if kind == "integers" and not all(isinstance(x, int) for x in params):
        raise CampaignError(f"{at}: integers takes whole numbers, got {params!r}")
    if kind in ("uniform", "integers") and a > b:
        raise CampaignError(f"{at}: {kind}: low must not be above high, got {params!r}")
    return Dispersion(path, kind, (a, b))


def _criterion(where: str, metric: str, text: Any) -> Criterion:
    at = f"{where}: [criteria] {metric}"
    m = CRITERION.match(text) if isinstance(text, str) else None
    limit = None
    if m:
        try:
            limit = float(m.group(2))
        except ValueError:
            limit = None
    if limit is None or not math.isfinite(limit):
        raise CampaignError(f"{at}: expected a comparison with a number, e.g. \"< 1.0\" "
                            f"(one of {', '.join(OPERATORS)}), got {text!r}")
    return Criterion(metric, m.group(1), limit)


# --- what needs the scenario ----------------------------------------------------------------

SEED_PATH = "sensors.seed"  # the scenario's noise seed, set to each flight's own seed


@dataclass(frozen=True)
class Checked:
    """What ``check`` learnt from the scenario: the summary's numeric fields, and whether the
    scenario has a noise seed to give each flight its own."""

    metrics: tuple[str, ...]
    seed_path: str | None


def check(campaign: Campaign) -> Checked:
    """Everything that can be wrong before a flight is flown, each error naming its entry:
    the scenario and the overrides load; every dispersion names a value of the scenario and
    its typical value is valid there; every controller exists; every criterion names a
    numeric field of the summary (of the scenario flown for one control period)."""
    from bridge.tools import inprocess, summary
    from bridge.wire import scenario as scn
    from flightsw.core import make_config

    where = campaign.source.name
    fixed = campaign.fixed_sets()
    try:
        scn.load(campaign.scenario)
    except scn.ScenarioError as exc:
        raise CampaignError(f"{where}: scenario: {exc}") from None
    try:
        sc = scn.load(campaign.scenario, fixed)
    except scn.ScenarioError as exc:
        raise CampaignError(f"{where}: [overrides] / until: {_unprefixed(exc)}") from None
    for d in campaign.dispersions:
        item = f"{d.path}={_toml(d.typical)}"
        try:
            scn.load(campaign.scenario, [*fixed, item])
        except scn.ScenarioError as exc:
            raise CampaignError(f"{where}: [dispersions] {d.path!r}: "
                                f"{_unprefixed(exc)}") from None
    for name in campaign.controllers:
        try:
            make_config(sc, name)
        except ValueError as exc:
            raise CampaignError(f"{where}: controllers: {exc}") from None
    try:
        scn.load(campaign.scenario, [*fixed, f"{SEED_PATH}=1"])
        seed_path = SEED_PATH
    except scn.ScenarioError:
        seed_path = None
    probe = scn.with_overrides(sc, max_time_s=1.0 / sc.timing.control_rate_hz)
    fields = summary.summarize(inprocess.fly_in_memory(probe, campaign.controllers[0]))
    metrics = tuple(k for k, v in fields.items()
                    if v is None or (isinstance(v, int | float) and not isinstance(v, bool)))
    for c in campaign.criteria:
        if c.metric not in metrics:
            raise CampaignError(f"{where}: [criteria] {c.metric}: not a numeric field of the "
                                f"summary (fields: {', '.join(metrics)})")
    return Checked(metrics, seed_path)


def _unprefixed(exc: Exception) -> str:
    """A --set error without its "--set 'ITEM': " head: the campaign names the entry."""
    return re.sub(r"^--set [^:]*'?: ", "", str(exc))
