"""``arc-sitl bench --campaign``: how fast a campaign flies on this machine.

Flies one campaign of the Vanguard's dispersed flights (``vanguard-pi``'s dispersions, one
controller, so every task is one flight and pays the whole per-task cost) on a local cluster
of 1 worker and then of 2, and reports flights per minute once the workers are up, against
the flight loop alone. Two references for the loop: the same flights' own loop time, as the
workers measured it (``wall_time_s``: what the campaign adds is the scenario with its
overrides, the summary, and the trip through Dask); and ``arc-sitl run --in-process`` of the
nominal flight, which records its log as it flies (what a user would fly one by one).
"""

from __future__ import annotations

import os
import statistics
import tempfile
from pathlib import Path

CONTROLLER = "pi-vanguard-scheduled"


def campaign_file(folder: Path, flights: int) -> Path:
    from bridge.tools.campaign import spec

    text = spec.resolve("vanguard-pi").read_text()
    text = text.replace('controllers = ["pi-vanguard-scheduled", "pi-vanguard"]',
                        f'controllers = ["{CONTROLLER}"]')
    text = text.replace("flights = 500", f"flights = {flights}")
    path = folder / "bench.toml"
    path.write_text(text)
    return path


def bench_campaign(flights: int = 100, workers=(1, 2), loop_runs: int = 5) -> dict:
    import pyarrow.parquet as pq

    from bridge.tools.bench import _fly, machine
    from bridge.tools.campaign.run import Options, run

    out: dict = {"machine": machine(), "load_average_before": os.getloadavg()[0],
                 "flights": flights, "controller": CONTROLLER}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        loops = [_fly("vanguard", True, tmp / f"run-{i}")["wall_time_s"]
                 for i in range(loop_runs)]
        out["run_in_process_loop_s_median"] = statistics.median(loops)
        path = campaign_file(tmp, flights)
        for k in workers:
            rep, folder = run(Options(str(path), workers=k, out=tmp / f"w{k}", progress=False))
            t = rep["timing"]
            own = pq.read_table(folder / "results.parquet").column("wall_time_s").to_pylist()
            per_flight = t["flying_s"] / t["flights_flown"] * k  # one worker's time a flight
            out[f"workers_{k}"] = {
                "flights_per_minute": t["flights_per_minute"],
                "startup_s": t["startup_s"],
                "seconds_per_flight_per_worker": per_flight,
                "flight_loop_s_mean": statistics.fmean(own),
                "overhead_over_own_loop": per_flight / statistics.fmean(own) - 1,
                "overhead_over_run_in_process": per_flight / out["run_in_process_loop_s_median"]
                - 1,
                "worker_busy_fraction": t["worker_busy_fraction"],
                "load_average": os.getloadavg()[0],
            }
    if 1 in workers and 2 in workers:
        out["speedup_2_over_1"] = (out["workers_2"]["flights_per_minute"]
                                   / out["workers_1"]["flights_per_minute"])
    out["load_average_after"] = os.getloadavg()[0]
    return out


def format_bench(r: dict) -> str:
    lines = [f"machine: {r['machine']} (load average {r['load_average_before']:.1f} before, "
             f"{r['load_average_after']:.1f} after)",
             f"campaign: {r['flights']} dispersed Vanguard flights to apogee, {r['controller']}",
             f"arc-sitl run --in-process flight loop (logging to MCAP): "
             f"{r['run_in_process_loop_s_median'] * 1e3:.0f} ms, median"]
    for key in sorted(k for k in r if k.startswith("workers_")):
        x = r[key]
        lines.append(
            f"{key.split('_')[1]} worker(s): {x['flights_per_minute']:6.0f} flights a minute, "
            f"{x['seconds_per_flight_per_worker'] * 1e3:.0f} ms a flight per worker against "
            f"its own loop's {x['flight_loop_s_mean'] * 1e3:.0f} ms "
            f"(overhead {100 * x['overhead_over_own_loop']:+.0f} %; "
            f"{100 * x['overhead_over_run_in_process']:+.0f} % against run --in-process), "
            f"workers up in {x['startup_s']:.1f} s, busy "
            f"{', '.join(f'{100 * b:.0f}' for b in x['worker_busy_fraction'])} % of the time, "
            f"load average {x['load_average']:.1f}")
    if "speedup_2_over_1" in r:
        lines.append(f"2 workers fly {r['speedup_2_over_1']:.2f} times as many flights a "
                     "minute as 1")
    return "\n".join(lines)
