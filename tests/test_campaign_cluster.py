"""Campaigns on real Dask clusters (docs/campaigns.md, "On a cluster" and "When things go
wrong"): the local cluster of ``arc-sitl campaign``, and a ``dask scheduler`` with two
``dask worker`` processes on loopback, as a user would start them. The campaign runs as its
own process, as a user starts it; the tests watch its results folder and the scheduler, and
kill real processes: a worker mid-flight, and the campaign itself."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq
import pytest

from sitl_helpers import ROOT, arc_sitl, own_ports

pytestmark = pytest.mark.integration

MACHINE_COLUMNS = ("wall_time_s", "realtime_factor")  # the machine's speed, not the flight's
SHORT = """\
scenario = "vanguard"
controllers = ["pi-vanguard-scheduled", "pi-vanguard"]
flights = 8
seed = 11
until = "apogee"

[overrides]
"timing.max_time_s" = 2.0

[dispersions]
"roll.misalignment" = { normal = [1e-5, 3e-6] }
"vehicle.dry_mass_kg" = { uniform = [4.9, 5.1] }
"sensors.gyro.bias" = { normal = [0.05, 0.02] }
"motor.scale" = { normal = [1.0, 0.02] }

[criteria]
max_abs_roll_rate_rad_s = "< 0.05"
saturated_fraction = "< 0.2"
"""
# whole flights to apogee, long enough that a campaign is still flying when a test kills
# something: the kill comes within milliseconds of the first recorded flights, of 16
LONG = SHORT.replace("flights = 8", "flights = 16").replace('"timing.max_time_s" = 2.0',
                                                            '"timing.max_time_s" = 60.0')


def campaign(*args: str, timeout: float = 600.0) -> subprocess.CompletedProcess:
    return arc_sitl("campaign", *args, "--no-progress", timeout=timeout)


def start_campaign(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "bridge.tools.cli", "campaign", *args,
                             "--no-progress"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def flights_recorded(out: Path) -> set[int]:
    """Flights with rows in the campaign's parts so far (a batch being written is left out)."""
    done = set()
    for p in sorted((out / "parts").glob("part-*.arrows")):
        try:
            reader = ipc.open_stream(pa.OSFile(str(p)))
            for batch in reader:
                done.update(batch.column("flight").to_pylist())
        except (pa.ArrowInvalid, OSError):
            pass
    return done


def rows(out: Path) -> list[dict]:
    return pq.read_table(out / "results.parquet").to_pylist()


def keys(rs: list[dict]) -> list[tuple[int, str]]:
    return [(r["flight"], r["controller"]) for r in rs]


def flight_values(rs: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in MACHINE_COLUMNS} for r in rs]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaigns")
    (d / "short.toml").write_text(SHORT)
    (d / "long.toml").write_text(LONG)
    return d


@pytest.fixture(scope="module")
def local_run(files, tmp_path_factory):
    """The short campaign on the local cluster, two workers, the worst flight kept."""
    out = tmp_path_factory.mktemp("local") / "run"
    r = campaign(str(files / "short.toml"), "--workers", "2", "--out", str(out),
                 "--keep-logs", "worst:1", "--json")
    assert r.returncode == 0, r.stderr
    return out, json.loads(r.stdout)


@pytest.fixture(scope="module")
def dask_cluster():
    """``dask scheduler`` and two ``dask worker`` processes on loopback; yields the
    scheduler's address and a client to watch it with."""
    from distributed import Client

    (port,) = own_ports(1)
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    try:
        for n in (1, 2):
            procs.append(subprocess.Popen(
                [*dask, "worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                 "--no-dashboard", "--name", f"w{n}"], cwd=ROOT, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL))
        client = Client(address, timeout=60)
        client.wait_for_workers(2, timeout=120)
        yield address, client
        client.shutdown()  # the scheduler and the workers, in order
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_a_local_campaign_writes_every_row_once_and_its_report(local_run):
    out, rep = local_run
    rs = rows(out)
    assert keys(rs) == [(i, k) for i in range(8) for k in ("pi-vanguard-scheduled",
                                                           "pi-vanguard")]
    assert all(r["error"] is None and r["end_reason"] == "max_time" for r in rs)
    assert (out / "results.csv").read_text().count("\n") == len(rs) + 1
    assert (out / "campaign.png").stat().st_size > 10_000
    assert json.loads((out / "campaign.json").read_text()) == rep
    for name, r in rep["controllers"].items():
        ours = [x for x in rs if x["controller"] == name]
        assert r["passed"] == sum(x["passed"] for x in ours) and r["flights"] == 8
        assert 0 <= r["ci95"][0] <= r["rate"] <= r["ci95"][1] <= 1
        assert set(r["worst"]) == {"max_abs_roll_rate_rad_s < 0.05", "saturated_fraction < 0.2"}
    assert rep["timing"]["workers"] == 2 and rep["timing"]["flights_flown"] == 16


def test_a_kept_log_is_the_campaigns_flight_and_replays_bit_for_bit(local_run):
    out, rep = local_run
    kept = rep["logs"]
    assert kept and all(e["same_as_campaign"] for e in kept)
    assert {len(e["worst_by"]) for e in kept} <= {1, 2}
    for e in kept:
        r = arc_sitl("replay", "--verify", str(out / e["file"]))
        assert r.returncode == 0 and r.stdout.startswith("identical"), r.stdout + r.stderr
    # the log carries the dispersed scenario, not the nominal one
    from bridge import logs

    e = kept[0]
    sc = logs.flight_scenario(logs.read(out / e["file"]))
    row = next(r for r in rows(out) if (r["flight"], r["controller"])
               == (e["flight"], e["controller"]))
    assert sc.roll.misalignment == row["roll.misalignment"] != 1e-5
    assert sc.motor.scale == row["motor.scale"]


def test_a_campaign_on_a_running_cluster_equals_the_local_one(dask_cluster, files, local_run,
                                                              tmp_path):
    address, client = dask_cluster
    out = tmp_path / "remote"
    r = campaign(str(files / "short.toml"), "--scheduler", address, "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert flight_values(rows(out)) == flight_values(rows(local_run[0]))


def test_a_worker_killed_mid_campaign_costs_only_its_flights(dask_cluster, files, tmp_path):
    address, client = dask_cluster
    client.wait_for_workers(2, timeout=120)
    pids = client.run(os.getpid)
    out = tmp_path / "killed"
    proc = start_campaign(str(files / "long.toml"), "--scheduler", address, "--out", str(out))
    try:
        victim = None
        deadline = time.monotonic() + 300
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            if flights_recorded(out):
                busy = {w: [int(str(k).split("-")[2]) for k in ks
                            if str(k).startswith("arc-flight-")]
                        for w, ks in client.processing().items()}
                busy = {w: fs for w, fs in busy.items() if fs}
                if busy:
                    victim, its_flights = next(iter(busy.items()))
                    os.kill(pids[victim], signal.SIGKILL)
                    in_flight_left = 16 - len(flights_recorded(out))
            time.sleep(0.005)
        assert victim is not None, "the campaign ended before a worker could be killed"
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert in_flight_left > 0
    rs = rows(out)
    assert sorted(keys(rs)) == sorted((i, k) for i in range(16)
                                      for k in ("pi-vanguard-scheduled", "pi-vanguard"))
    assert all(r["error"] is None for r in rs), [r["error"] for r in rs if r["error"]]
    # the flights the killed worker had were flown by another, once
    assert all(sum(r["flight"] == f for r in rs) == 2 for f in its_flights)
    assert victim not in client.scheduler_info(n_workers=-1)["workers"]


def test_a_killed_campaign_resumes_without_flying_a_flight_twice(dask_cluster, files, tmp_path):
    address, client = dask_cluster
    client.wait_for_workers(2, timeout=120)
    out = tmp_path / "resumed"
    args = (str(files / "long.toml"), "--scheduler", address, "--out", str(out))
    proc = start_campaign(*args)
    try:
        deadline = time.monotonic() + 300
        while len(flights_recorded(out)) < 2 and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()[1]
            time.sleep(0.005)
        proc.kill()  # SIGKILL: no chance to tidy up
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    before = flights_recorded(out)
    assert 2 <= len(before) < 16
    r = campaign(*args, "--resume")
    assert r.returncode == 0, r.stderr
    parts = sorted((out / "parts").glob("part-*.arrows"))
    assert len(parts) == 2
    second = set(ipc.open_stream(pa.OSFile(str(parts[1]))).read_all()
                 .column("flight").to_pylist())
    assert second == set(range(16)) - before  # only what the first run had not recorded
    rs = rows(out)
    assert sorted(keys(rs)) == sorted((i, k) for i in range(16)
                                      for k in ("pi-vanguard-scheduled", "pi-vanguard"))


def test_ctrl_c_stops_a_local_campaign_in_order_for_resume(files, tmp_path):
    """Ctrl-C reaches the whole process group, the local cluster's workers too: the campaign
    says what it kept and how to go on; the workers leave it the signal, without a trace."""
    out = tmp_path / "interrupted"
    # Python leaves Ctrl-C ignored if it starts with it ignored, as a suite started in the
    # background of a shell does: the campaign gets the handler a terminal's process has
    with_ctrl_c = ("import runpy, signal, sys; signal.signal(signal.SIGINT, "
                   "signal.default_int_handler); sys.argv[0] = 'arc-sitl'; "
                   "runpy.run_module('bridge.tools.cli', run_name='__main__')")
    proc = subprocess.Popen([sys.executable, "-c", with_ctrl_c, "campaign",
                             str(files / "long.toml"), "--workers", "1", "--out", str(out),
                             "--no-progress"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
                            start_new_session=True)  # its own group, as a terminal gives it
    try:
        deadline = time.monotonic() + 300
        while not flights_recorded(out) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()[1]
            time.sleep(0.005)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "flights of this run recorded; --resume completes the campaign" in err
    assert "Traceback" not in err, err
    assert 1 <= len(flights_recorded(out)) < 16


def test_an_unreachable_scheduler_is_a_clear_error_within_10_s(files, tmp_path):
    (port,) = own_ports(1)
    t0 = time.monotonic()
    r = campaign(str(files / "short.toml"), "--scheduler", f"tcp://127.0.0.1:{port}",
                 "--out", str(tmp_path / "x"))
    elapsed = time.monotonic() - t0
    assert r.returncode == 2
    assert f"--scheduler tcp://127.0.0.1:{port}: no Dask scheduler answered" in r.stderr
    assert elapsed < 10


def test_bad_input_is_refused_before_anything_is_flown_or_written(files, tmp_path):
    bad = files / "bad.toml"
    bad.write_text(SHORT.replace('"motor.scale" = { normal = [1.0, 0.02] }',
                                 '"motor.scael" = { normal = [1.0, 0.02] }'))
    r = campaign(str(bad), "--out", str(tmp_path / "x"))
    assert r.returncode == 2
    assert "bad.toml: [dispersions] 'motor.scael': no field 'scael' in [motor]" in r.stderr
    assert not (tmp_path / "x").exists()


def test_a_local_cluster_takes_no_fixed_port_and_its_workers_shut_down_quietly():
    """Dask's scheduler starts an HTTP server even without a dashboard, on its fixed port
    8787 unless told otherwise: a local campaign's takes a free loopback port, so that two
    campaigns (or a campaign and anything else on 8787) never contend for it."""
    from bridge.tools.campaign.run import connect

    client, cluster = connect(None, 1)
    try:
        http = cluster.scheduler.http_server
        assert http.address == "127.0.0.1" and http.port not in (0, 8787), (http.address,
                                                                           http.port)
        # and its workers drop the heartbeat's lost-scheduler error of a shutdown, nothing else
        seen = client.run(_what_the_worker_log_keeps)
        assert list(seen.values()) == [[False, True, True]], seen
    finally:
        client.close()
        cluster.close()


def _what_the_worker_log_keeps() -> list[bool]:
    """In a worker: whether its ``distributed.worker`` logger keeps each of three records."""
    import logging

    from bridge.tools.campaign.flight import HEARTBEAT_LOST

    log = logging.getLogger("distributed.worker")
    return [log.filter(logging.LogRecord("distributed.worker", logging.ERROR, __file__, 1, m,
                                         None, None))
            for m in (f"{HEARTBEAT_LOST}.", "Heartbeat to scheduler failed", "Stopping worker")]
