"""``arc-sitl bench`` and ``bench --crash``, the commands behind the README's speed and
crash-loss figures, run as a user runs them (one run each: the figures themselves are the
machine's, and are not judged here)."""

from __future__ import annotations

import json

import pytest

from sitl_helpers import arc_sitl

pytestmark = pytest.mark.integration


def test_bench_flies_both_configurations_and_reports_their_speed():
    r = arc_sitl("bench", "--runs", "1", "--json")
    assert r.returncode == 0, r.stderr
    b = json.loads(r.stdout)
    assert b["runs"] == 1 and b["scenario"] == "vanguard" and "cores" in b["machine"]
    for label in ("three_process_lockstep", "in_process"):
        x = b[label]
        assert 0 < x["realtime_factor_min"] <= x["realtime_factor_median"] \
            <= x["realtime_factor_max"]
        # one run: the step time is the flight's wall time over its 2,025 steps
        assert x["wall_per_control_step_us_median"] == pytest.approx(
            20.25 / x["realtime_factor_median"] / 2025 * 1e6, rel=0.01)
        assert x["dropped_messages_total"] == 0  # lockstep and in-process lose nothing
    text = arc_sitl("bench", "--runs", "1")
    assert text.returncode == 0 and "realtime factor median" in text.stdout


def test_bench_crash_reports_what_a_killed_recorder_lost():
    """Each mode is killed once, 2 s into its flight: what is lost is the simulated time the
    plant had flown beyond the log's last message, never negative."""
    r = arc_sitl("bench", "--crash", "--runs", "1", "--json")
    assert r.returncode == 0, r.stderr
    losses = json.loads(r.stdout)["crash_loss_s"]
    assert set(losses) == {"lockstep", "realtime"}
    for mode, values in losses.items():
        assert len(values) == 1 and values[0] >= 0.0, (mode, values)
