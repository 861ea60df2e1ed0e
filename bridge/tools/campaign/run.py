"""``arc-sitl campaign FILE``: fly a campaign on a Dask cluster and report it.

A local cluster of worker processes by default (processes, not threads: the plant's kernel
and the flight loop are Python and numba, and hold the GIL), or any running Dask scheduler
by address (``--scheduler tcp://HOST:8786``). One task per dispersed flight; each flies it
with every controller (``flight.fly_flight``). Rows are appended to the results store as
tasks finish; a worker that dies loses only the tasks it was running, which Dask gives to
another worker (a flight that takes down workers again and again is recorded as failed, with
Dask's ``KilledWorker`` as its error).

The output folder holds the campaign file and its scenario as flown, ``manifest.json`` (the
campaign's fingerprint, which ``--resume`` checks), ``parts/`` (the rows as they came),
``results.parquet`` and ``results.csv``, ``campaign.json``, ``campaign.png`` and, with
``--keep-logs worst:K``, ``logs/`` with the full logs of the K worst flights by each
criterion per controller, flown again for it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import signal
import tempfile
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from bridge.tools.campaign import report, spec, store
from bridge.tools.campaign.flight import (
    Plan,
    QuietShutdown,
    WarmWorker,
    error_row,
    fly_flight,
    fly_log,
    same_row,
)
from bridge.tools.campaign.spec import CampaignError

CONNECT_TIMEOUT_S = 4.0  # an unreachable scheduler is an error after this long
WORKERS_TIMEOUT_S = 60.0  # a scheduler without workers, likewise


class CampaignInterrupted(CampaignError):
    """Stopped by the user; what was flown is kept for ``--resume``."""


@dataclass
class Options:
    campaign: str
    flights: int | None = None
    workers: int | None = None
    scheduler: str | None = None
    out: Path | None = None
    resume: bool = False
    keep_logs: int = 0  # --keep-logs worst:K
    until: str | None = None
    progress: bool = False  # a bar of the flights on stderr (bridge.tools.progress)


def parse_keep_logs(text: str) -> int:
    kind, _, k = text.partition(":")
    if kind != "worst" or not k.isdigit() or int(k) < 1:
        raise CampaignError(f"--keep-logs {text!r}: expected worst:K, e.g. worst:5")
    return int(k)


def run(opts: Options) -> tuple[dict, Path]:
    """Fly the campaign (or what an interrupted one has left) and write its report."""
    if opts.scheduler and opts.workers is not None:
        raise CampaignError("--workers sizes a local cluster; a --scheduler's cluster has "
                            "the workers it has")
    if opts.workers is not None and opts.workers < 1:
        raise CampaignError(f"--workers must be at least 1, got {opts.workers}")
    c = spec.load(opts.campaign, opts.flights, opts.until)
    timing: dict = {}
    kept: list[dict] = []
    with _lazy_client(opts) as client:
        if opts.scheduler:  # an unreachable cluster is the first thing to know
            client()
        checked = spec.check(c)
        toml_name, files = _scenario_files(c)
        fingerprint = _fingerprint(c, checked, files)
        plan = Plan(c, checked.metrics, checked.seed_path, toml_name, files, fingerprint)
        out = _prepare_out(opts, c, plan)
        sch = store.schema(plan)
        with store.ResultStore(out, sch) as st:
            done = st.done(c.controllers)
            todo = [i for i in range(c.flights) if i not in done]
            if todo:
                timing = _fly(client(), plan, todo, st, opts.progress, c.flights - len(todo))
        rows = store.combine(out, sch, c.flights, c.controllers).to_pylist()
        if opts.keep_logs:
            kept = _keep_logs(client(), plan, rows, opts.keep_logs, out)
    rep = report.build(rows, plan, worst_k=max(5, opts.keep_logs))
    rep.update(timing=timing, logs=kept)
    (out / "campaign.json").write_text(json.dumps(rep, indent=2) + "\n")
    report.plot(rows, plan, rep, out / "campaign.png")
    return rep, out


# --- the output folder ------------------------------------------------------------------------


def _scenario_files(c: spec.Campaign) -> tuple[str, tuple[tuple[str, bytes], ...]]:
    """The scenario as a file and the data files beside it (``scenario.write``): what every
    worker flies, wherever it runs."""
    from bridge.wire import scenario as scn

    path, data = scn.read(c.scenario)
    with tempfile.TemporaryDirectory() as tmp:
        scn.write(data, path, Path(tmp) / path.name)
        files = tuple(sorted((f.name, f.read_bytes()) for f in Path(tmp).iterdir()))
    return path.name, files


def _fingerprint(c: spec.Campaign, checked: spec.Checked, files) -> str:
    h = hashlib.sha256(json.dumps({"campaign": c.fingerprint_data(),
                                   "metrics": checked.metrics, "seed_path": checked.seed_path},
                                  sort_keys=True).encode())
    for name, data in files:
        h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    return h.hexdigest()


def _prepare_out(opts: Options, c: spec.Campaign, plan: Plan) -> Path:
    from bridge.tools.launcher import default_out_dir

    if opts.resume and not opts.out:
        raise CampaignError("--resume needs the --out folder of the campaign to complete")
    out = Path(opts.out) if opts.out else default_out_dir(f"campaign-{c.source.stem}")
    manifest = out / "manifest.json"
    if manifest.is_file():
        if not opts.resume:
            raise CampaignError(f"{out} already holds a campaign: --resume completes it, or "
                                "choose another --out")
        theirs = json.loads(manifest.read_text()).get("fingerprint")
        if theirs != plan.fingerprint:
            raise CampaignError(f"{out} holds another campaign (its file, scenario, seed, "
                                "controllers, dispersions, criteria or until differ): "
                                "--resume completes only the same campaign")
    elif out.exists() and any(out.iterdir()):
        raise CampaignError(f"{out} exists and is not empty, and holds no campaign: choose "
                            "another --out")
    out.mkdir(parents=True, exist_ok=True)
    (out / "scenario").mkdir(exist_ok=True)
    for name, data in plan.files:
        (out / "scenario" / name).write_bytes(data)
    if c.source.resolve() != (out / "campaign.toml").resolve():  # resumed from its own copy
        shutil.copyfile(c.source, out / "campaign.toml")
    manifest.write_text(json.dumps({"fingerprint": plan.fingerprint, "flights": c.flights,
                                    "campaign": c.source.name, "scenario": plan.toml_name,
                                    "controllers": list(c.controllers),
                                    "columns": plan.columns()}, indent=2) + "\n")
    return out


# --- the cluster ------------------------------------------------------------------------------


@contextmanager
def _lazy_client(opts: Options):
    """``client()`` connects (or starts the local cluster) on first use, so a campaign with
    nothing left to fly starts nothing."""
    held: dict = {}

    def client():
        if "client" not in held:
            held["client"], held["cluster"] = connect(opts.scheduler, opts.workers)
        return held["client"]

    try:
        yield client
    finally:
        if "client" in held:
            held["client"].close()
            if held["cluster"] is not None:
                held["cluster"].close()


def connect(scheduler: str | None, workers: int | None):
    """(client, the local cluster or None)."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise CampaignError(f"--scheduler {scheduler}: no Dask scheduler answered within "
                                f"{CONNECT_TIMEOUT_S:g} s ({exc})") from None
        try:
            client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
        except TimeoutError:
            client.close()
            raise CampaignError(f"--scheduler {scheduler}: no worker joined within "
                                f"{WORKERS_TIMEOUT_S:g} s") from None
        return client, None
    n = workers or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                    else os.cpu_count() or 1)
    # The workers start with Ctrl-C ignored (a process keeps an ignored SIGINT across exec,
    # and Python then installs no handler of its own): Ctrl-C goes to the campaign, which
    # stops them in order, instead of each worker dying with a traceback of its own.
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: leave signals alone
        previous = None
    try:
        # No dashboard; the scheduler's HTTP server (health, metrics), which Dask starts even
        # so, on a free loopback port rather than Dask's fixed 8787: two campaigns at once
        # must not contend for it.
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address="127.0.0.1:0",
                               scheduler_kwargs={"dashboard": False},
                               silence_logs=logging.ERROR)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    client = Client(cluster)
    client.register_plugin(QuietShutdown())
    return client, cluster


def _fly(client, plan: Plan, todo: list[int], st: store.ResultStore, progress: bool,
         already: int) -> dict:
    from distributed import get_task_stream

    with get_task_stream(client) as stream:
        timing = _fly_all(client, plan, todo, st, progress, already)
    busy: dict[str, float] = {}
    for task in stream.data:
        for ss in task.get("startstops", ()):
            if ss.get("action") == "compute":
                busy[task["worker"]] = busy.get(task["worker"], 0.0) + ss["stop"] - ss["start"]
    # how much of the flying time the workers spent flying: near 1, the cluster was never
    # short of work, and a slower rate is the cores' (shared with other work), not Dask's
    timing["worker_busy_fraction"] = sorted(b / timing["flying_s"] for b in busy.values())
    return timing


def _fly_all(client, plan: Plan, todo: list[int], st: store.ResultStore, progress: bool,
             already: int) -> dict:
    from distributed import as_completed

    from bridge.tools.progress import bar as progress_bar

    c = plan.campaign
    t0 = time.perf_counter()
    try:
        client.register_plugin(WarmWorker(plan))  # waits for every worker's warm-up
    except Exception as exc:  # noqa: BLE001 - whatever a worker raised
        raise CampaignError(f"the workers could not get ready to fly ({type(exc).__name__}: "
                            f"{exc}): every worker needs arc-sitl installed, the same version "
                            "as the machine that starts the campaign") from None
    plan_f = client.scatter(plan, broadcast=True, hash=False)
    run_id = uuid.uuid4().hex[:8]  # keys of this run alone, whoever else uses the cluster
    futures = {client.submit(fly_flight, plan_f, i, key=f"arc-flight-{i}-{run_id}"): i
               for i in todo}
    t1 = time.perf_counter()
    bar = progress_bar(c.flights, "campaign", "flight", progress, initial=already,
                       smoothing=0.1)
    try:
        for fut in as_completed(futures):
            i = futures.pop(fut)
            try:
                rows = fut.result()
            except Exception as exc:  # noqa: BLE001 - the flight's end, not the campaign's
                base = {"flight": i, "seed": c.flight_seed(i), **c.values(i)}
                rows = [error_row(plan, dict(base, controller=k), f"{type(exc).__name__}: "
                                  f"{exc}") for k in c.controllers]
            st.append(rows)
            fut.release()
            bar.update(1)
    except KeyboardInterrupt:
        client.cancel(list(futures))
        raise CampaignInterrupted(f"interrupted: {st.appended // len(c.controllers)} "
                                  f"flights of this run recorded; --resume completes "
                                  "the campaign") from None
    finally:
        bar.close()
    t2 = time.perf_counter()
    flown = len(todo) * len(c.controllers)
    workers = len(client.scheduler_info(n_workers=-1)["workers"])
    return {"workers": workers, "startup_s": t1 - t0, "flying_s": t2 - t1,
            "flights_flown": flown, "flights_per_minute": 60.0 * flown / (t2 - t1)}


def _keep_logs(client, plan: Plan, rows: list[dict], k: int, out: Path) -> list[dict]:
    """Fly the k worst flights by each criterion again, per controller, with their logs."""
    from distributed import as_completed

    c = plan.campaign
    wanted: dict[tuple[int, str], list[str]] = {}
    for name in c.controllers:
        rs = [r for r in rows if r["controller"] == name]
        for crit in c.criteria:
            for w in report.worst(rs, crit, k, ()):
                wanted.setdefault((w["flight"], name), []).append(crit.text)
    logs = out / "logs"
    if logs.exists():
        shutil.rmtree(logs)  # an earlier run's worst may not be the worst now
    logs.mkdir()
    by_key = {(r["flight"], r["controller"]): r for r in rows}
    plan_f = client.scatter(plan, broadcast=True, hash=False)
    futures = {client.submit(fly_log, plan_f, i, name, pure=False): (i, name)
               for i, name in wanted}
    kept = []
    for fut in as_completed(futures):
        i, name = futures[fut]
        entry = {"flight": i, "controller": name, "worst_by": wanted[(i, name)]}
        try:
            data, row = fut.result()
        except Exception as exc:  # noqa: BLE001
            entry["error"] = f"{type(exc).__name__}: {exc}"
        else:
            f = logs / f"flight-{i:05d}-{name}.mcap"
            f.write_bytes(data)
            entry.update(file=str(f.relative_to(out)),
                         same_as_campaign=same_row(row, by_key[(i, name)]))
        kept.append(entry)
    return sorted(kept, key=lambda e: (e["flight"], c.controllers.index(e["controller"])))
