"""``arc-sitl bench``: the speed figures the README quotes, measured on this machine.

Flies the default scenario N times three-process lockstep and N times in-process, and reports
the realtime factor (simulated time over the wall time of the flight loop, startup excluded),
the wall time per control step, and what was dropped.
"""

from __future__ import annotations

import os
import platform
import statistics
import tempfile
from pathlib import Path

from .launcher import RunOptions, run


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}")


def bench(runs: int = 5, scenario: str = "vanguard") -> dict:
    results: dict = {"machine": machine(), "scenario": scenario, "runs": runs}
    with tempfile.TemporaryDirectory() as tmp:
        for label, in_process in (("three_process_lockstep", False), ("in_process", True)):
            factors, per_step, dropped = [], [], 0
            for i in range(runs):
                s, _ = run(RunOptions(scenario=scenario, in_process=in_process, plot=False,
                                      out=Path(tmp) / f"{label}-{i}"))
                factors.append(s["realtime_factor"])
                per_step.append(s["wall_time_s"] / s["control_steps"])
                dropped += s["dropped_messages"]
            results[label] = {
                "realtime_factor_median": statistics.median(factors),
                "realtime_factor_min": min(factors),
                "realtime_factor_max": max(factors),
                "wall_per_control_step_us_median": statistics.median(per_step) * 1e6,
                "dropped_messages_total": dropped,
            }
    return results


def format_bench(r: dict) -> str:
    lines = [f"machine: {r['machine']}", f"scenario: {r['scenario']}, {r['runs']} runs each"]
    for label in ("three_process_lockstep", "in_process"):
        x = r[label]
        lines.append(
            f"{label:24s} realtime factor median {x['realtime_factor_median']:6.1f}x "
            f"(min {x['realtime_factor_min']:.1f}, max {x['realtime_factor_max']:.1f}), "
            f"{x['wall_per_control_step_us_median']:.0f} us per control step, "
            f"dropped {x['dropped_messages_total']}")
    return "\n".join(lines)
