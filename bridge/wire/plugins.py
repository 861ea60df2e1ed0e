"""Where vehicles and control laws are found: by name, with nothing to register.

A vehicle ``kind`` is the module ``plant_server.vehicles.<kind>`` and a control law ``name``
the module ``flightsw.laws.<name>`` (``-`` in a name stands for ``_`` in the module's). A team
with its vehicle in a package of its own publishes it under the entry-point group
``arc_sitl.vehicles`` (or ``arc_sitl.laws``) instead, ``kind = "package.module"``. Either way
adding one changes no module of the stack.

A vehicle module defines ``VEHICLE`` (a ``bridge.wire.vehicle.VehicleSpec``), a law module
``LAW`` (a ``bridge.wire.vehicle.LawSpec``). Looking one up imports only its declarations; a
vehicle's simulation and a law's design code load when they are first used.
"""

from __future__ import annotations

import importlib
import pkgutil
import re
from functools import cache
from importlib.metadata import entry_points

PACKAGES = {"vehicles": ("plant_server.vehicles", "VEHICLE"), "laws": ("flightsw.laws", "LAW")}
_NAME = re.compile(r"[a-z][a-z0-9-]*\Z")


class PluginError(LookupError):
    """No vehicle or law of that name; the message lists the ones there are."""


@cache
def load(group: str, name: str):
    """The ``VEHICLE`` or ``LAW`` object of plug-in ``name`` in ``group`` ("vehicles" or
    "laws")."""
    package, attr = PACKAGES[group]
    found = [ep for ep in entry_points(group=f"arc_sitl.{group}") if ep.name == name]
    if found:
        module = found[0].load()
    elif _NAME.match(name):
        try:
            module = importlib.import_module(f"{package}.{name.replace('-', '_')}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{package}.{name.replace('-', '_')}":
                raise  # the plug-in exists and failed to import something of its own
            raise PluginError(f"unknown {group[:-1]} '{name}' (known: "
                              f"{', '.join(names(group))})") from None
    else:
        raise PluginError(f"unknown {group[:-1]} '{name}' (known: {', '.join(names(group))})")
    spec = getattr(module, attr, None)
    if spec is None:
        raise PluginError(f"{module.__name__} defines no {attr}: not a {group[:-1]} module")
    return spec


def names(group: str) -> list[str]:
    """Every plug-in of a group, built in or installed."""
    package, _ = PACKAGES[group]
    mod = importlib.import_module(package)
    built_in = [m.name.replace("_", "-") for m in pkgutil.iter_modules(mod.__path__)
                if not m.name.startswith("_")]  # _name: a plug-in's helper module
    installed = [ep.name for ep in entry_points(group=f"arc_sitl.{group}")]
    return sorted(set(built_in + installed))


def vehicle(kind: str):
    return load("vehicles", kind)


def law(name: str):
    return load("laws", name)
