"""``arc-sitl run --print-gains``: the controller a scenario flies, as numbers, for flight
software outside the stack to fly the same (``arc-fsw-c``'s defaults are the default flight's).

The same for every law: its parameters as a ground station sees them (``Law.params``, e.g.
``RR_KP``), then every field of the configuration ``flightsw.core.make_config`` designs, by
name (nested records flattened, ``gains.kp``).
"""

from __future__ import annotations

import math
from typing import Any


def _flat(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if hasattr(value, "_asdict"):  # a NamedTuple of the configuration
        for k, v in value._asdict().items():
            _flat(f"{prefix}{k}.", v, out)
    elif isinstance(value, (bool, int, float, str)) or value is None:
        out[prefix[:-1]] = value
    elif isinstance(value, tuple) and all(isinstance(x, (int, float)) for x in value):
        out[prefix[:-1]] = list(value)
    # anything else (the law object itself) is not a number to fly


def controller_gains(scenario: str, sets: list[str], controller: str | None,
                     anti_windup: str) -> dict[str, Any]:
    """The scenario's controller (``controller``: another of its controllers, or a preset)."""
    from bridge.wire import scenario as scn
    from flightsw.core import controller_name, initial_state, law_options, make_config

    sc = scn.load(scenario, sets)
    cfg = make_config(sc, controller, **law_options(anti_windup))
    state = initial_state(cfg)
    config: dict[str, Any] = {}
    for k, v in cfg._asdict().items():
        if k != "law":
            _flat(f"{k}.", v, config)
    return {
        "scenario": sc.name,
        "controller": controller or controller_name(sc),
        "law": cfg.law.name,
        "parameters": {p.name: p.get(cfg, state) for p in cfg.law.params(cfg)},
        "configuration": config,
    }


def _num(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.10g}"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_num(x) for x in v) + "]"
    return "none" if v is None else str(v)


def format_gains(g: dict[str, Any]) -> str:
    lines = [f"{g['scenario']}: controller {g['controller']} ({g['law']} law)"]
    if g["parameters"]:
        lines.append("parameters:")
        lines += [f"  {name:16s} {_num(v)}" for name, v in g["parameters"].items()]
    lines.append("configuration:")
    lines += [f"  {name} = {_num(v)}" for name, v in g["configuration"].items()]
    return "\n".join(lines)
