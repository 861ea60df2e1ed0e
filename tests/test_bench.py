"""``arc-sitl bench`` and ``bench --crash``, the commands behind the README's speed and
crash-loss figures, run as a user runs them (one run each: the figures themselves are the
machine's, and are not judged here)."""

from __future__ import annotations

import json
import os

import pytest

from sitl_helpers import arc_sitl

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("quick", [
    pytest.param(True, id="100Hz"),
    pytest.param(False, id="with-1kHz", marks=pytest.mark.slow),  # 20,000 lockstep steps more
])
def test_bench_reports_every_figure_of_the_speed_table_and_its_ratios(quick):
    """One run of each configuration: every figure the README's table quotes is there, each
    ratio is its two figures' (one run: the ratio of the run's own), nothing was dropped, and
    the text form says the same."""
    from bridge.tools.bench import format_bench

    r = arc_sitl("bench", "--runs", "1", "--json", *(["--quick"] if quick else []))
    assert r.returncode == 0, r.stderr
    b = json.loads(r.stdout)
    assert b["runs"] == 1 and b["scenario"] == "vanguard" and "cores" in b["machine"]
    assert b["zenoh_rtt_us"] > 0 and 0 < b["startup_s"] < b["inprocess_command_s"]
    assert ("lockstep_step_us_1khz" in b) == (not quick)
    for key in ("",) if quick else ("", "_1khz"):
        lock, inproc = b["lockstep_step_us" + key], b["inprocess_step_us" + key]
        physics = b["physics_step_us" + key]
        assert 0 < physics < inproc
        assert b["lockstep_step_per_rtt" + key] == pytest.approx(lock / b["zenoh_rtt_us"])
        assert b["inprocess_step_per_physics" + key] == pytest.approx(inproc / physics)
        # the realtime factor is the same flight's: control period over the step
        period_us = 10_000 if key == "" else 1_000
        assert b["lockstep_realtime_factor" + key] == pytest.approx(period_us / lock, rel=0.01)
        assert b["dropped_messages" + key] == 0  # lockstep and in-process lose nothing
        cpu = b["lockstep_cpu_per_step_us" + key]
        assert set(cpu) == {"plant-server", "flightsw", "arc-bridge"}
        assert all(v > 0 for v in cpu.values())
        assert b["lockstep_cores_busy" + key] == pytest.approx(
            sum(cpu.values()) / (lock * os.cpu_count()))
    split = b["lockstep_split_us"]
    assert split["plant_work"] + split["answer_wait"] == pytest.approx(
        b["lockstep_step_us"], rel=0.1)
    # one run: the hops' round trips are the run's own hops over its own round trip
    assert b["lockstep_hops_per_rtt"] == pytest.approx(split["hops"] / b["zenoh_rtt_us"])
    # and over the round trip of processes as busy before they answer, timed after the flights
    assert b["zenoh_rtt_after_work_us"] > 0
    assert b["lockstep_hops_per_rtt_after_work"] == pytest.approx(
        split["hops"] / b["zenoh_rtt_after_work_us"])
    text = format_bench(b)
    assert "round trips" in text and "physics kernel" in text and "% busy" in text
    assert "after the same work" in text
    assert ("1 kHz loop" in text) == (not quick)


def test_bench_crash_reports_what_a_killed_recorder_lost():
    """Each mode is killed once, 2 s into its flight: what is lost is the simulated time the
    plant had flown beyond the log's last message, never negative."""
    r = arc_sitl("bench", "--crash", "--runs", "1", "--json")
    assert r.returncode == 0, r.stderr
    losses = json.loads(r.stdout)["crash_loss_s"]
    assert set(losses) == {"lockstep", "realtime"}
    for mode, values in losses.items():
        assert len(values) == 1 and values[0] >= 0.0, (mode, values)


def test_a_round_trip_after_work_leaves_the_echos_work_out():
    """The bench's floor for a loop with work: the echo, another process, spins 20 ms before
    each answer and each time is the round trip less that: never negative (the echo did
    work), and far below the work (it was taken out), whatever the hops cost here."""
    from bridge.tools.pingpong import round_trips

    work = 0.020
    times = round_trips(20, warmup=5, work_s=(0.001, work))
    assert len(times) == 20
    assert min(times) > 0.0
    assert sorted(times)[10] < work
