"""The import rule of docs/architecture.md, "Code layout": the layers of the code base, read
from every import statement (module-level and inside functions) of every module."""

from __future__ import annotations

import ast

from sitl_helpers import ROOT

PACKAGES = ("bridge", "flightsw", "plant_server")


def _module(path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports() -> dict[str, set[str]]:
    """module -> the project modules it imports."""
    out: dict[str, set[str]] = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            mod = _module(path)
            found = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    found |= {a.name for a in node.names}
                elif isinstance(node, ast.ImportFrom):
                    if node.level:
                        base = mod.split(".")[: -node.level + (path.name == "__init__.py")]
                        name = ".".join(base + ([node.module] if node.module else []))
                    else:
                        name = node.module or ""
                    found.add(name)
            out[mod] = {m for m in found if m.split(".")[0] in PACKAGES}
    return out


def _layer(mod: str) -> str:
    if mod.startswith("bridge.wire"):
        return "wire"
    if mod.startswith("bridge.tools"):
        return "tools"
    return mod.split(".")[0]


ALLOWED = {
    "wire": {"wire"},
    "plant_server": {"wire", "plant_server"},
    "flightsw": {"wire", "flightsw"},
    "bridge": {"wire", "bridge"},
    "tools": {"wire", "bridge", "tools", "plant_server", "flightsw"},
}
EXCEPTIONS = {("bridge.replay", "flightsw")}  # replay re-flies the flight software


def test_every_import_goes_down_the_layers():
    wrong = []
    for mod, deps in _imports().items():
        for dep in deps:
            layer = _layer(dep)
            if layer not in ALLOWED[_layer(mod)] and (mod, layer) not in EXCEPTIONS:
                wrong.append(f"{mod} imports {dep}")
    assert wrong == []


def test_the_rule_sees_imports_inside_functions_too():
    imports = _imports()
    assert "plant_server.vehicles._rocket_plant" in imports["plant_server.vehicles.rocket"]
    assert "flightsw.core" in imports["bridge.tools.launcher"]  # inside run()
