"""What a Dask worker runs: one dispersed flight, flown by every controller, as result rows;
and, for the logs a campaign keeps, one flight again with its full log.

Workers import this module once and keep it across flights (``WarmWorker`` flies a one-period
flight when a worker joins, so the first real flight does not pay for the imports; the rocket's
kernel compiles once a worker's flights add up to what compiling costs, ``_rocket_kernel.plan``).
The scenario travels with the plan as file contents (``Plan.files``), so a worker on another
machine flies exactly the files the campaign was started with; each worker process writes them
to a folder of its own once.
"""

from __future__ import annotations

import atexit
import math
import shutil
import tempfile
import traceback
from dataclasses import dataclass
from pathlib import Path

from distributed.diagnostics.plugin import WorkerPlugin

from bridge.tools.campaign.spec import Campaign

KEYS = ("flight", "controller", "seed")  # a row's identity, then its values, metrics, verdicts


@dataclass(frozen=True)
class Plan:
    """Everything a worker needs to fly any flight of a campaign."""

    campaign: Campaign
    metrics: tuple[str, ...]  # the summary's numeric fields, one column each
    seed_path: str | None  # the scenario's noise seed, or None if it has none
    toml_name: str  # the scenario file among ``files``
    files: tuple[tuple[str, bytes], ...]  # the scenario and the data files beside it
    fingerprint: str

    def sets(self, i: int) -> list[str]:
        """Flight i's scenario overrides: the fixed ones, its noise seed, its values."""
        from bridge.tools.campaign.spec import _toml

        out = self.campaign.fixed_sets()
        if self.seed_path:
            out.append(f"{self.seed_path}={self.campaign.flight_seed(i)}")
        out += [f"{path}={_toml(v)}" for path, v in self.campaign.values(i).items()]
        return out

    def columns(self) -> list[str]:
        c = self.campaign
        return [*KEYS, *(d.path for d in c.dispersions), *self.metrics, "end_reason",
                *(k.column for k in c.criteria), "passed", "error"]


_SCENARIO_DIRS: dict[str, Path] = {}  # per worker process: fingerprint -> the scenario file


def scenario_file(plan: Plan) -> Path:
    path = _SCENARIO_DIRS.get(plan.fingerprint)
    if path is None:
        folder = Path(tempfile.mkdtemp(prefix="arc-campaign-"))
        atexit.register(shutil.rmtree, folder, True)
        for name, data in plan.files:
            (folder / name).write_bytes(data)
        path = _SCENARIO_DIRS[plan.fingerprint] = folder / plan.toml_name
    return path


def fly_flight(plan: Plan, i: int) -> list[dict]:
    """Flight i flown by every controller: one row each. A flight that raises is a row with
    its error and every criterion failed; it does not stop the others."""
    from bridge.tools import inprocess, summary
    from bridge.tools.launcher import RunOptions, run_metadata
    from bridge.wire import scenario as scn

    c = plan.campaign
    base = {"flight": i, "seed": c.flight_seed(i), **c.values(i)}
    try:
        sc = scn.load(str(scenario_file(plan)), plan.sets(i))
    except scn.ScenarioError as exc:  # a drawn value the scenario refuses
        return [error_row(plan, dict(base, controller=k), str(exc)) for k in c.controllers]
    rows = []
    for name in c.controllers:
        meta = run_metadata(sc, RunOptions(in_process=True), name)  # as arc-sitl run's
        try:
            s = summary.summarize(inprocess.fly_in_memory(sc, name, meta))
        except Exception as exc:  # noqa: BLE001 - any failure of a flight is its result
            rows.append(error_row(plan, dict(base, controller=name), _why(exc)))
            continue
        rows.append(verdict(plan, dict(base, controller=name), s))
    return rows


def verdict(plan: Plan, row: dict, s: dict) -> dict:
    """The row of a flown flight: its metrics and the criteria's verdicts."""
    for m in plan.metrics:
        v = s.get(m)
        row[m] = float(v) if isinstance(v, int | float) else None
    row["end_reason"] = str(s.get("end_reason", ""))
    ok = True
    for k in plan.campaign.criteria:
        row[k.column] = k.holds(row[k.metric])
        ok = ok and row[k.column]
    row.update(passed=ok, error=None)
    return row


def error_row(plan: Plan, row: dict, error: str) -> dict:
    row.update({m: None for m in plan.metrics})
    row.update({k.column: False for k in plan.campaign.criteria})
    row.update(end_reason="error", passed=False, error=error)
    return row


def _why(exc: Exception) -> str:
    where = traceback.extract_tb(exc.__traceback__)[-1]
    return f"{type(exc).__name__}: {exc} ({Path(where.filename).name}:{where.lineno})"


def fly_log(plan: Plan, i: int, controller: str) -> tuple[bytes, dict]:
    """Flight i by ``controller`` again, as ``arc-sitl run --in-process --set ...`` flies it:
    its log (which carries the dispersed scenario, for ``arc-sitl replay --verify``) and its
    row, to check against the campaign's."""
    from bridge.tools.launcher import RunOptions, run

    c = plan.campaign
    with tempfile.TemporaryDirectory(prefix="arc-campaign-log-") as tmp:
        s, out = run(RunOptions(scenario=str(scenario_file(plan)), controller=controller,
                                in_process=True, sets=plan.sets(i), out=Path(tmp),
                                plot=False))
        data = (out / "flight.mcap").read_bytes()
    row = verdict(plan, {"flight": i, "controller": controller, "seed": c.flight_seed(i),
                         **c.values(i)}, s)
    return data, row


def same_row(a: dict, b: dict, skip=("wall_time_s", "realtime_factor")) -> bool:
    """Rows equal value for value (NaN equal to NaN), but for the machine's speed."""
    def same(x, y):
        return x == y or (isinstance(x, float) and isinstance(y, float)
                          and math.isnan(x) and math.isnan(y))
    return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a if k not in skip)


HEARTBEAT_LOST = "Failed to communicate with scheduler during heartbeat"


class QuietShutdown(WorkerPlugin):
    """For the workers of a campaign's own local cluster: Dask's worker logs an error with a
    traceback when the scheduler closes their connection as the cluster shuts down between two
    heartbeats (dask/distributed#5371, #7105), which on Ctrl-C reads as if the campaign had
    failed. The scheduler lives in the campaign's process, so its loss is only ever that; the
    message is dropped, everything else the workers log stays."""

    name = "arc-sitl-quiet-shutdown"

    def setup(self, worker) -> None:
        import logging

        logging.getLogger("distributed.worker").addFilter(drop_heartbeat_lost)


def drop_heartbeat_lost(record) -> bool:
    """A logging filter: False for the heartbeat's lost-scheduler error, True for the rest."""
    return not str(record.msg).startswith(HEARTBEAT_LOST)


class WarmWorker(WorkerPlugin):
    """On every worker, now and when one joins later: write the scenario and load the flight
    modules, by flying one control period."""

    name = "arc-sitl-campaign"

    def __init__(self, plan: Plan):
        self.plan = plan

    def setup(self, worker) -> None:
        from bridge.tools import inprocess
        from bridge.wire import scenario as scn

        sc = scn.load(str(scenario_file(self.plan)), self.plan.campaign.fixed_sets())
        sc = scn.with_overrides(sc, max_time_s=1.0 / sc.timing.control_rate_hz)
        inprocess.fly_in_memory(sc, self.plan.campaign.controllers[0])
