"""``arc-sitl compare``: the thesis's controller study, flown again.

Flies one scenario once per controller preset of its study (in one process, lockstep, the same
disturbance and the same seeded sensor noise for each), and reports per controller:

- ``final_abs_roll_rate_rad_s``: |true roll rate| at the end of the flight;
- ``steady_state_error_rad_s``: |mean of reference - true roll rate| over the last quarter of
  the flight;
- ``peak_abs_fin_deg`` and ``rms_fin_deg``: of the fin command;
- ``saturated_fraction``: of control steps whose command was limited;
- ``chatter``: the fin command's total variation per second of flight,
  ``sum |fin_k - fin_k-1| / T`` [deg/s]. A smooth loop moves its fins a few deg/s; one that
  amplifies sensor noise, hundreds;
- ``peak_abs_roll_rate_rad_s`` and ``rms_roll_rate_rad_s``: of the true roll rate's error
  from the reference, over the whole flight;
- ``settling_time_s``: the last time the roll rate was more than ``SETTLE_BAND_RAD_S`` from
  the reference;
- ``reverse_overshoot_pct``: the largest error of the opposite sign to the first excursion
  (the first beyond the band), in percent of the largest error of the first excursion's sign.
  Above 100 %, the loop overshoots the other way by more than it first let the roll go.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

from bridge.tools.launcher import RunOptions, run
from bridge.tools.summary import FlightLog

STUDIES: dict[str, tuple[str, ...]] = {
    "ksp": ("p-ksp", "pd-ksp", "pi-ksp", "pid-ksp", "pid-ksp-thesis"),
    "vanguard": ("pi-vanguard", "pi-vanguard-slow", "pi-vanguard-strong",
                 "pi-vanguard-scheduled", "pi-vanguard-slow-scheduled",
                 "pi-vanguard-strong-scheduled"),
}
METRICS = ("final_abs_roll_rate_rad_s", "steady_state_error_rad_s", "peak_abs_fin_deg",
           "rms_fin_deg", "saturated_fraction", "chatter", "peak_abs_roll_rate_rad_s",
           "rms_roll_rate_rad_s", "settling_time_s", "reverse_overshoot_pct")
SETTLE_BAND_RAD_S = 0.05


def metrics(mcap: Path) -> tuple[dict[str, float], dict[str, list[float]]]:
    """The study's figures of one flight, and the series behind them for the plot."""
    flight = FlightLog(mcap)
    truth, control = flight.truth, flight.control
    t_end = truth[-1].t_ns
    tail = [r for r in truth if r.t_ns >= 0.75 * t_end]
    ref = control[-1].reference_rad_s
    fins = [math.degrees(r.output_rad) for r in control]
    duration = (control[-1].t_ns - control[0].t_ns) * 1e-9 or 1.0
    err = [r.roll_rate_rad_s - ref for r in truth]
    times = [r.t_ns * 1e-9 for r in truth]
    outside = [t for t, e in zip(times, err, strict=True) if abs(e) > SETTLE_BAND_RAD_S]
    first = next((e for e in err if abs(e) > SETTLE_BAND_RAD_S), 0.0)
    same = max((e * math.copysign(1.0, first) for e in err), default=0.0)
    other = max((-e * math.copysign(1.0, first) for e in err), default=0.0)
    figures = {
        "final_abs_roll_rate_rad_s": abs(truth[-1].roll_rate_rad_s),
        "steady_state_error_rad_s": abs(sum(ref - r.roll_rate_rad_s for r in tail)
                                        / len(tail)),
        "peak_abs_fin_deg": max(abs(f) for f in fins),
        "rms_fin_deg": math.sqrt(sum(f * f for f in fins) / len(fins)),
        "saturated_fraction": sum(r.saturated for r in control) / len(control),
        "chatter": sum(abs(b - a) for a, b in zip(fins, fins[1:], strict=False)) / duration,
        "peak_abs_roll_rate_rad_s": max(abs(e) for e in err),
        "rms_roll_rate_rad_s": math.sqrt(sum(e * e for e in err) / len(err)),
        "settling_time_s": outside[-1] if outside else 0.0,
        "reverse_overshoot_pct": 100.0 * other / same if first and same > 0 else 0.0,
    }
    series = {"t_s": [r.t_ns * 1e-9 for r in truth],
              "roll_rate_rad_s": [r.roll_rate_rad_s for r in truth],
              "tc_s": [r.t_ns * 1e-9 for r in control], "fin_deg": fins}
    return figures, series


def compare(scenario: str, out: Path | None = None,
            presets: tuple[str, ...] | None = None) -> dict[str, dict[str, float]]:
    """Fly each preset; returns preset -> figures. Writes compare.json and compare.png."""
    names = presets or STUDIES.get(scenario)
    if not names:
        raise ValueError(f"no controller study for scenario '{scenario}' "
                         f"(studies: {', '.join(STUDIES)}; or name the presets)")
    results: dict[str, dict[str, float]] = {}
    series: dict[str, dict[str, list[float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            _, run_dir = run(RunOptions(scenario=scenario, controller=name, in_process=True,
                                        plot=False, out=Path(tmp) / name))
            results[name], series[name] = metrics(run_dir / "flight.mcap")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "compare.json").write_text(json.dumps(results, indent=2) + "\n")
        plot(series, out / "compare.png", scenario)
    return results


def plot(series: dict[str, dict[str, list[float]]], png: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for name, s in series.items():
        ax[0].plot(s["t_s"], s["roll_rate_rad_s"], label=name, lw=1)
        ax[1].plot(s["tc_s"], s["fin_deg"], label=name, lw=0.8)
    ax[0].set_ylabel("roll rate [rad/s]")
    ax[1].set_ylabel("fin command [deg]")
    ax[1].set_xlabel("simulated time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"controller study: {title}")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


SHORT = {"final_abs_roll_rate_rad_s": "final |p|", "steady_state_error_rad_s": "ss error",
         "peak_abs_fin_deg": "peak fin", "rms_fin_deg": "rms fin", "saturated_fraction": "sat",
         "chatter": "chatter", "peak_abs_roll_rate_rad_s": "peak |p|",
         "rms_roll_rate_rad_s": "rms p", "settling_time_s": "settle s",
         "reverse_overshoot_pct": "reverse %"}


def table(results: dict[str, dict[str, float]]) -> str:
    """One row per controller; the columns are METRICS (units: rad/s, deg, deg/s, s, %)."""
    width = max([len(n) for n in results] + [10]) + 1
    head = f"{'controller':{width}s}" + "".join(f"{SHORT[m]:>10s}" for m in METRICS)
    rows = [head]
    for name, r in results.items():
        rows.append(f"{name:{width}s}" + "".join(f"{r[m]:10.4g}" for m in METRICS))
    return "\n".join(rows)
