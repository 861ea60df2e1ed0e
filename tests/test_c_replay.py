"""``arc-sitl replay LOG --verify --controller c``: a flight the Python loop flew, re-flown by
the flight computer's C law (``flightsw.c_law.replay_step``) on the recorded samples, and the
difference from the recorded commands measured: the float32 effect."""

from __future__ import annotations

import dataclasses
import math
import re

import pytest

from bridge import replay
from bridge.wire import contract as c
from flightsw import c_law
from flightsw.core import make_config

from sitl_helpers import arc_sitl

pytestmark = pytest.mark.integration

FIRST = re.compile(r"first divergence at step (\d+) \(t = [\d.]+ s, sample (\d+)\): actuator 0 "
                   r"recorded (\S+) rad, now (\S+) rad, a difference of (\S+) rad")
LARGEST = re.compile(r"largest difference (\S+) rad at t = ([\d.]+) s; (\d+) of (\d+) steps "
                     r"differ")


@pytest.fixture(scope="module")
def built():
    if c_law.compiler() is None:
        pytest.skip("no C compiler: set CC or install cc to build flightsw/c")
    c_law.build()


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory, built):
    out = tmp_path_factory.mktemp("python-flight")
    proc = arc_sitl("run", "--in-process", "--out", str(out), "--no-plot", "--set",
                    "controller.preset='pi-vanguard'")  # the C loop's fixed gains
    assert proc.returncode == 0, proc.stderr
    return out / "flight.mcap"


def _c_law_by_hand(log):
    """The C loop stepped over the log's control steps directly, without ``refly``: (index of
    the first differing step, recorded, C command, the largest difference, steps that
    differ)."""
    flight = replay.read_flight(log)
    loop = c_law.CLaw().loop(make_config(flight.scenario))
    by_seq = {m.seq: m for _, m in flight.sensors if not isinstance(m, c.ClockTick)}
    first, worst, differ = None, 0.0, 0
    for k, step in enumerate(flight.control):
        fin, _ = loop.step_sample(by_seq[step.sample_seq])
        if fin != step.output_rad:
            differ += 1
            first = first or (k, step.output_rad, fin)
            worst = max(worst, abs(fin - step.output_rad))
    return first, worst, differ, len(flight.control)


def test_the_c_law_re_flies_the_flight_and_the_difference_is_measured(flight_log):
    proc = arc_sitl("replay", str(flight_log), "--verify", "--controller", "c")
    assert proc.returncode == 1, proc.stderr  # it differs, as float32 does
    m, largest = FIRST.search(proc.stdout), LARGEST.search(proc.stdout)
    assert m and largest, proc.stdout
    (k, recorded, fin), worst, differ, steps = _c_law_by_hand(flight_log)
    assert int(m[1]) == k and float(m[3]) == recorded and float(m[4]) == fin
    assert float(m[5]) == pytest.approx(abs(fin - recorded), rel=1e-5)
    assert float(largest[1]) == pytest.approx(worst, rel=1e-5)
    assert (int(largest[3]), int(largest[4])) == (differ, steps)
    # a few float32 steps of the fins' 0.17 rad: 2^-24 of it is 1.0e-8 rad
    assert 0.0 < worst < 1e-6


def test_a_log_re_flown_by_the_c_law_verifies_against_python_the_same(flight_log, tmp_path):
    out = tmp_path / "c.mcap"
    proc = arc_sitl("replay", str(flight_log), "--controller", "c", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert replay.read_flight(out).meta["reflown_with"] == "c"
    again = arc_sitl("replay", str(out), "--verify")  # now the Python law against the C one
    first = arc_sitl("replay", str(flight_log), "--verify", "--controller", "c")
    assert LARGEST.search(again.stdout)[1] == LARGEST.search(first.stdout)[1]


@pytest.mark.parametrize("flags", [["--controller", "pi-vanguard-scheduled"],
                                   ["--controller", "open-loop", "--fin-deg", "2"]])
def test_a_flight_the_c_law_cannot_fly_is_refused(tmp_path, built, flags):
    proc = arc_sitl("run", "--in-process", "--max-time", "0.5", "--out", str(tmp_path),
                    "--no-plot", *flags)
    assert proc.returncode == 0, proc.stderr
    proc = arc_sitl("replay", str(tmp_path / "flight.mcap"), "--verify", "--controller", "c")
    assert proc.returncode == 2
    assert "the C loop has fixed gains, no gain schedule and no fixed fin deflection" \
        in proc.stderr


def test_gains_changed_in_flight_are_refused_by_a_fixed_gain_law(flight_log):
    flight = replay.read_flight(flight_log)

    def change(accepted: bool) -> c.ParamChange:
        return c.ParamChange(seq=0, t_ns=0, step=10, name="RR_KP", old=2.89,
                             new=3.0 if accepted else 2.89, requested=3.0, accepted=accepted,
                             source="mavlink 255/190", reason="" if accepted else "refused")

    with pytest.raises(ValueError, match="RR_KP changed in flight"):
        replay.refly(dataclasses.replace(flight, params=[change(True)]),
                     step_with=c_law.replay_step)
    infos = replay.refly(dataclasses.replace(flight, params=[change(False)]),  # not applied
                         step_with=c_law.replay_step)
    assert len(infos) == len(flight.control) and not math.isnan(infos[-1].output_rad)
