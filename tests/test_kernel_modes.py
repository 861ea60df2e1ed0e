"""The rocket's and the booster's kernels run interpreted until compiling pays
(``_rocket_kernel.plan``, ``_booster_kernel.plan``); the two give the same flight, bit for bit,
so which one ran never shows in a log."""

from __future__ import annotations

import json

import pytest

from bridge.wire import contract as c
from plant_server.vehicles import _rocket_kernel as kn

from sitl_helpers import fresh_python, read_messages

# Both ways in one fresh process (this one may have compiled the kernel already): first with
# compiling put out of reach, then compiled. The flight's own reports carry its wall-clock
# figures; everything else must be equal.
BOTH_WAYS = """
import json, sys
from pathlib import Path
from bridge.tools import fixed_runs, inprocess
from bridge.wire import scenario as scn
from plant_server.vehicles import _booster_kernel, _rocket_kernel

name, seconds, out = sys.argv[1], float(sys.argv[2]), Path(sys.argv[3])
sc = scn.with_overrides(scn.load(name), max_time_s=seconds)
kn = _booster_kernel if name == "booster" else _rocket_kernel
_rocket_kernel.COMPILE_AT_STEPS = _booster_kernel.COMPILE_AT_STEPS = 10**15
modes = []
for mode in ("interpreted", "compiled"):
    if mode == "compiled":
        kn.compile()
    inprocess.fly(sc, out / f"{mode}.mcap")
    if getattr(sc, "roll", None) is not None:
        point = fixed_runs.fixed_scenario(sc, *fixed_runs.TABLE_4_1[2])
        fixed_runs.fly_point(point, out / f"{mode}-point.mcap", 2.0)
    modes.append("compiled" if kn.compiled() else "interpreted")
print(json.dumps(modes))
"""


@pytest.mark.integration
@pytest.mark.parametrize("name", ["vanguard", "ksp", "booster"])  # ISA, physics roll; KSP's air,
# its TF; the booster's own kernel (and its design, in the flight software, along the way)
def test_the_interpreted_and_the_compiled_kernel_fly_the_same_flight(name, tmp_path):
    assert json.loads(fresh_python(BOTH_WAYS, name, "3", str(tmp_path))) == [
        "interpreted", "compiled"]
    pairs = [("interpreted.mcap", "compiled.mcap")]
    if name == "vanguard":  # a fixed condition of the thesis's table 4.1 too
        pairs.append(("interpreted-point.mcap", "compiled-point.mcap"))
    reports = {c.KEY_PLANT_REPORT, c.KEY_FSW_REPORT, c.KEY_BRIDGE_REPORT}
    for a, b in pairs:
        left, right = read_messages(tmp_path / a), read_messages(tmp_path / b)
        assert set(left) == set(right)
        for topic in sorted(set(left) - reports):
            assert left[topic] == right[topic], f"{a} and {b} differ on {topic}"
        assert len(left[c.KEY_TRUTH]) > 10, (a, {k: len(v) for k, v in left.items()})


def test_the_kernel_is_compiled_once_the_steps_told_of_reach_the_mark(monkeypatch):
    calls = []
    monkeypatch.setattr(kn, "_planned", 0)
    monkeypatch.setattr(kn, "compile", lambda: calls.append(kn._planned))
    kn.plan(kn.COMPILE_AT_STEPS - 1)
    assert calls == []  # one short flight: interpreted
    kn.plan(0)
    kn.plan(-5)  # nothing to fly counts as nothing
    assert calls == []
    kn.plan(1)  # the next flight reaches it: compiled from then on
    assert calls == [kn.COMPILE_AT_STEPS]
    kn.plan(3)
    assert calls == [kn.COMPILE_AT_STEPS, kn.COMPILE_AT_STEPS + 3]  # compile is idempotent


def test_a_long_flight_compiles_the_kernel_and_a_short_one_does_not(monkeypatch):
    from bridge.wire import scenario as scn
    from plant_server.vehicles._rocket_plant import RocketPlant

    told = []
    monkeypatch.setattr(kn, "plan", told.append)
    sc = scn.load("vanguard")
    RocketPlant(scn.with_overrides(sc, max_time_s=2.0))
    RocketPlant(sc)
    assert told == [2_000, round(sc.timing.max_time_s * sc.timing.physics_rate_hz)]


def test_a_long_booster_flight_compiles_its_kernel_and_a_short_one_does_not(monkeypatch):
    from bridge.wire import scenario as scn
    from plant_server.vehicles import _booster_kernel as bk

    told = []
    monkeypatch.setattr(bk, "plan", told.append)
    sc = scn.load("booster")
    for seconds in (2.0, sc.timing.max_time_s):
        flight = scn.with_overrides(sc, max_time_s=seconds)
        flight.vehicle_spec.plant(flight)
    rate = 1e9 / sc.timing.physics_step_ns
    assert told == [round(2.0 * rate), round(sc.timing.max_time_s * rate)]
    assert told[0] < bk.COMPILE_AT_STEPS <= told[1]
