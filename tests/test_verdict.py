"""The summary's verdict: a flight that is not under control says so, with when and what to
try (``bridge.tools.summary.verdict``, ``[verdict]`` of the scenario)."""

from __future__ import annotations

import json
from typing import NamedTuple

import pytest

from bridge.tools.launcher import RunOptions, run
from bridge.tools.summary import _swings, verdict_line
from bridge.wire import scenario as scn

from sitl_helpers import arc_sitl


class Step(NamedTuple):
    t_ns: int
    outputs: tuple[float, ...]
    saturated: bool


class OneCommand:
    @staticmethod
    def commands_of(r: Step) -> tuple[float, ...]:
        return r.outputs


def _steps(commands, dt=0.01):
    return [Step(round(i * dt * 1e9), (u,), abs(u) >= 1.0) for i, u in enumerate(commands)]


def test_swings_between_the_stops_are_chained_while_they_come_close_together():
    bang = [1.0, 1.0, -1.0, -1.0, 1.0, 0.2, -1.0, 1.0]  # four swings, 0.01-0.02 s apart
    assert _swings(_steps(bang), OneCommand, 0, 1.0, 0.5) == pytest.approx(
        [0.02, 0.04, 0.06, 0.07])
    # a command that only touches one stop, or comes back short of the other, never swings
    assert _swings(_steps([1.0, 0.0, 1.0, -0.9, 1.0]), OneCommand, 0, 1.0, 0.5) == []
    # two swings far apart are two chains of one
    slow = [1.0] + [0.0] * 100 + [-1.0] + [0.0] * 100 + [1.0]
    assert len(_swings(_steps(slow), OneCommand, 0, 1.0, 0.5)) == 1


@pytest.fixture(scope="module")
def thesis_gains(tmp_path_factory):
    s, _ = run(RunOptions(scenario="vanguard", controller="pi-vanguard", in_process=True,
                          plot=False, out=tmp_path_factory.mktemp("fixed")))
    return s


def test_the_thesis_fixed_gains_are_not_under_control_and_the_verdict_says_why(thesis_gains):
    v = thesis_gains["verdict"]
    assert v["under_control"] is False
    saturated, cycle, rate = v["problems"]
    assert saturated.startswith("commands at their limit for 60 % of the flight")
    assert "swung between its stops" in cycle and "(a limit cycle)" in cycle
    assert rate.startswith("roll_rate_rad_s reached 3.3")
    assert "--controller pi-vanguard-scheduled" in v["advice"]
    line = verdict_line(thesis_gains)
    assert line.startswith("verdict: NOT under control: commands at their limit")
    assert line.endswith("(docs/thesis-study.md#the-vanguard-designs)")


def test_the_verdict_is_the_last_line_a_user_sees(tmp_path):
    proc = arc_sitl("run", "--in-process", "--no-plot", "--out", str(tmp_path),
                    "--controller", "pi-vanguard", "--max-time", "6")
    assert proc.returncode == 0, proc.stderr
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith("verdict: NOT under control:")
    s = json.loads((tmp_path / "summary.json").read_text())
    assert last == verdict_line(s)


@pytest.mark.parametrize(("item", "named"), [
    ("verdict.max_abs={spin_rad_s = 1.0}", r"\[verdict\] max_abs.spin_rad_s: not a field"),
    ("verdict.max_abs={roll_rate_rad_s = 'x'}", r"max_abs.roll_rate_rad_s: expected a number"),
    ("verdict.max_saturated_fraction=1.5", r"\[verdict\] max_saturated_fraction: must be a"),
    ("verdict.limits=1", r"no field 'limits' in \[verdict\]"),
])
def test_a_malformed_verdict_names_the_field(item, named):
    with pytest.raises(scn.ScenarioError, match=named):
        scn.load("vanguard", [item])
