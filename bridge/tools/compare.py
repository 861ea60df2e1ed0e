"""``arc-sitl compare``: a scenario's controller study, flown again.

The study is the scenario's ``[[study]]`` list: each run names a controller (a preset of the
scenario's law, or one of its ``[controllers.NAME]``) and optionally ``--set`` overrides (the
cart-pendulum's -0.1 rad start). Every run is flown in one process, in lockstep, with the
same disturbance and the same seeded sensor noise, and measured by the vehicle's study
figures (``VehicleSpec.study_metrics``): the thesis's roll figures for the rocket
(``plant_server.vehicles.rocket.roll_study_metrics``), each state's excursions and the
commands' size for a state-space vehicle (``bridge.wire.vehicle.state_study_metrics``).
``--controllers`` flies other controllers instead.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from bridge.tools.launcher import RunOptions, run
from bridge.tools.progress import bar
from bridge.tools.summary import FlightLog
from bridge.wire import scenario as scn


def study(sc: scn.Scenario, controllers: tuple[str, ...] | None = None
          ) -> list[scn.StudyRun]:
    """The runs to fly: the named controllers, else the scenario's ``[[study]]``."""
    if controllers:
        return [scn.StudyRun(label=name, controller=name) for name in controllers]
    if not sc.study:
        with_study = [n for n in scn.builtin_names() if scn.load(n).study]
        raise ValueError(f"no controller study for scenario '{sc.name}' (studies: "
                         f"{', '.join(with_study)}; or name the controllers)")
    return list(sc.study)


def metrics(mcap: Path) -> tuple[dict[str, float], dict]:
    """The study's figures of one flight, and the series behind them for the plot."""
    flight = FlightLog(mcap)
    sc = flight.scenario
    return sc.vehicle_spec.study_metrics(sc, flight.truth, flight.control,
                                         sc.law_for(flight.meta.get("controller")))


def compare(scenario: str, out: Path | None = None,
            controllers: tuple[str, ...] | None = None, sets: list[str] = (),
            progress: bool = False) -> dict[str, dict[str, float]]:
    """Fly each run; returns label -> figures. Writes compare.json and compare.png. ``sets``
    (``PATH=VALUE``) apply to every run, before the run's own; ``progress``: a bar of the
    runs on stderr (``bridge.tools.progress``)."""
    try:
        sc = scn.load(scenario, list(sets))
    except scn.ScenarioError as exc:
        raise ValueError(f"compare --scenario {scenario}: {exc}") from None
    runs = study(sc, controllers)
    results: dict[str, dict[str, float]] = {}
    series: dict[str, dict] = {}
    with (tempfile.TemporaryDirectory() as tmp,
          bar(len(runs), "compare", "flight", progress) as done):
        for i, r in enumerate(runs):
            _, run_dir = run(RunOptions(scenario=scenario, controller=r.controller or None,
                                        sets=[*sets, *r.sets], in_process=True,
                                        plot=False, out=Path(tmp) / f"run{i}"))
            results[r.label], series[r.label] = metrics(run_dir / "flight.mcap")
            done.update()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "compare.json").write_text(json.dumps(results, indent=2) + "\n")
        plot(series, out / "compare.png", sc.name)
    return results


def plot(series: dict[str, dict], png: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(next(iter(series.values())))
    fig, ax = plt.subplots(len(names), 1, figsize=(10, 2.6 * len(names) + 0.6), sharex=True,
                           squeeze=False)
    for a, name in zip((x[0] for x in ax), names, strict=True):
        for label, s in series.items():
            t, v = s[name]
            a.plot(t, v, label=label, lw=0.9)
        a.set_ylabel(name)
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    ax[-1][0].set_xlabel("simulated time [s]")
    fig.suptitle(f"controller study: {title}")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def table(results: dict[str, dict[str, float]]) -> str:
    """One row per run, one column per figure (names shortened to fit); with more figures
    than fit a terminal's width, one row per figure instead."""
    metrics_ = list(next(iter(results.values())))
    if len(metrics_) > 12:
        width = max(len(m) for m in metrics_) + 1
        col = max(12, max(len(n) for n in results) + 1)
        rows = [f"{'':{width}s}" + "".join(f"{n:>{col}s}" for n in results)]
        rows += [f"{m:{width}s}" + "".join(f"{r[m]:{col}.4g}" for r in results.values())
                 for m in metrics_]
        return "\n".join(rows)
    width = max([len(n) for n in results] + [10]) + 1
    short = [_short(m) for m in metrics_]
    col = max(10, max(len(s) for s in short) + 1)
    rows = [f"{'controller':{width}s}" + "".join(f"{s:>{col}s}" for s in short)]
    for name, r in results.items():
        rows.append(f"{name:{width}s}" + "".join(f"{r[m]:{col}.4g}" for m in metrics_))
    return "\n".join(rows)


SHORT = {"final_abs_roll_rate_rad_s": "final |p|", "steady_state_error_rad_s": "ss error",
         "peak_abs_fin_deg": "peak fin", "rms_fin_deg": "rms fin", "saturated_fraction": "sat",
         "chatter": "chatter", "peak_abs_roll_rate_rad_s": "peak |p|",
         "rms_roll_rate_rad_s": "rms p", "settling_time_s": "settle s",
         "reverse_overshoot_pct": "reverse %"}


def _short(name: str) -> str:
    return SHORT.get(name, name.replace("_peak_abs_error", " peak|e|")
                     .replace("_reverse_overshoot_pct", " rev%").replace("_final_error", " e_f"))
