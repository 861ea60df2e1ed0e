"""``arc-sitl bench``: the speed figures the README quotes, measured on this machine.

Flies the default scenario N times each in three-process lockstep and in-process, at its own
100 Hz and with a 1 kHz IMU and loop, and measures, in the same minutes, what each figure is
held against: a Zenoh round trip between two processes (``bridge.tools.pingpong``) for the
lockstep step, the plant's physics kernel for one control period for the in-process step.
After each run's flights the round trip is timed again with each side first busy as long as
that run's 100 Hz lockstep flight's plant and flight software were: the transport's floor for
a loop with that much work, against which the flight's own hops are held.
A shared machine's speed drifts by a quarter from minute to minute; the ratios do not.
"""

from __future__ import annotations

import os
import platform
import statistics
import tempfile
from pathlib import Path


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


RATES = {"100 Hz": [], "1 kHz": ["--set", "timing.imu_rate_hz=1000",
                                  "--set", "timing.control_rate_hz=1000"]}


def _fly(scenario: str, in_process: bool, out: Path, extra: list[str] = ()) -> dict:
    """One ``arc-sitl run`` as a user starts it, in a fresh process: a figure measured inside
    a long-lived process that has already flown (and read back) other flights is lower. The
    summary gets the whole command's wall time as ``command_s``."""
    import json
    import subprocess
    import sys
    import time

    from bridge.tools.launcher import LaunchError

    cmd = [sys.executable, "-m", "bridge.tools.cli", "run", "--scenario", scenario, "--no-plot",
           "--out", str(out), *extra] + (["--in-process"] if in_process else [])
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise LaunchError(proc.stderr.strip() or f"arc-sitl run exited {proc.returncode}")
    return dict(json.loads((out / "summary.json").read_text()), command_s=wall)


def physics_step_s(scenario: str = "vanguard", extra: list[str] = (), periods: int = 2000,
                   ) -> float:
    """The plant kernel alone for one control period [s, median]: ``advance`` of the period's
    physics steps with the fins held, compiled and warm, no sensors, no I/O."""
    import time

    from bridge.wire import scenario as scn

    sets = [extra[k + 1] for k in range(0, len(extra), 2)]
    sc = scn.load(scenario, sets)
    t = sc.timing
    steps = t.imu_period_ns // t.physics_step_ns
    per_period = t.control_period_ns // t.imu_period_ns
    cmds = (0.0,) * len(sc.vehicle_spec.actuators(sc))
    plant = sc.vehicle_spec.plant(sc)
    for _ in range(50):  # compile and warm
        plant.advance(cmds, steps)
    times = []
    clock = time.perf_counter
    for _ in range(periods):
        t0 = clock()
        for _ in range(per_period):
            plant.advance(cmds, steps)
        times.append(clock() - t0)
    return statistics.median(times)


def bench(runs: int = 5, scenario: str = "vanguard", progress: bool = False,
          rates: tuple[str, ...] = tuple(RATES)) -> dict:
    """Every figure of the speed table, the runs interleaved (a Zenoh ping-pong, then each
    configuration's flight, ``runs`` times) so that a ratio compares figures of the same
    minutes of a shared machine. Each ratio is taken run by run, then its median reported."""
    from bridge.tools.pingpong import round_trips
    from bridge.tools.progress import bar

    configs = [(rate, mode) for rate in rates for mode in ("lockstep", "in_process")]
    raw: dict = {cfg: [] for cfg in configs}
    rtt, physics, worked = [], {rate: [] for rate in rates}, []
    with (tempfile.TemporaryDirectory() as tmp,
          bar(len(configs) * runs, "bench", "flight", progress) as done):
        for i in range(runs):
            rtt.append(statistics.median(round_trips(1000)))
            for rate in rates:
                physics[rate].append(physics_step_s(scenario, RATES[rate], periods=500))
            for rate, mode in configs:
                s = _fly(scenario, mode == "in_process",
                         Path(tmp) / f"{rate}-{mode}-{i}".replace(" ", ""), RATES[rate])
                done.update()
                raw[(rate, mode)].append(s)
            if "100 Hz" in rates:
                lock = raw[("100 Hz", "lockstep")][-1]
                worked.append(statistics.median(round_trips(1000, work_s=(
                    lock["lockstep_plant_work_mean_s"], lock["lockstep_fsw_work_mean_s"]))))
    return _figures(raw, rtt, physics, scenario, runs, rates, worked)


def _med(xs) -> float:
    return statistics.median(xs)


def _figures(raw: dict, rtt: list, physics: dict, scenario: str, runs: int,
             rates: tuple[str, ...], worked: list) -> dict:
    def step(s):
        return s["wall_time_s"] / s["control_steps"]

    r: dict = {"machine": machine(), "scenario": scenario, "runs": runs,
               "zenoh_rtt_us": _med(rtt) * 1e6}
    for rate in rates:
        key = "" if rate == "100 Hz" else "_1khz"
        lock, inproc = raw[(rate, "lockstep")], raw[(rate, "in_process")]
        r[f"lockstep_step_us{key}"] = _med([step(s) for s in lock]) * 1e6
        r[f"inprocess_step_us{key}"] = _med([step(s) for s in inproc]) * 1e6
        r[f"physics_step_us{key}"] = _med(physics[rate]) * 1e6
        r[f"lockstep_step_per_rtt{key}"] = _med(
            [step(s) / t for s, t in zip(lock, rtt, strict=True)])
        r[f"inprocess_step_per_physics{key}"] = _med(
            [step(s) / p for s, p in zip(inproc, physics[rate], strict=True)])
        r[f"lockstep_realtime_factor{key}"] = _med([s["realtime_factor"] for s in lock])
        r[f"inprocess_realtime_factor{key}"] = _med([s["realtime_factor"] for s in inproc])
        r[f"dropped_messages{key}"] = sum(s["dropped_messages"] for s in lock + inproc)
        # what a step costs the machine, by process, and how busy that keeps its cores:
        # near 100 %, a step waits for the CPU, not for the transport
        r[f"lockstep_cpu_per_step_us{key}"] = {
            p: _med([s["cpu_per_step_s"][p] for s in lock]) * 1e6
            for p in lock[0]["cpu_per_step_s"]}
        r[f"lockstep_cores_busy{key}"] = _med(
            [sum(s["cpu_per_step_s"].values()) / (step(s) * (os.cpu_count() or 1))
             for s in lock])
        if key == "":
            # the whole in-process command less its flight loop: imports, compiling, the
            # scenario, the summary, writing the log
            r["startup_s"] = _med([s["command_s"] - s["wall_time_s"] for s in inproc])
            r["inprocess_command_s"] = _med([s["command_s"] for s in inproc])
            split = [k for k in lock[0] if k.startswith("lockstep_") and k.endswith("_mean_s")]
            r["lockstep_split_us"] = {k[len("lockstep_"):-len("_mean_s")]:
                                      _med([s[k] for s in lock]) * 1e6 for k in split}
            # the two hops of a step against the ping-pong's round trip of the same run: 1
            # would be the transport alone
            r["lockstep_hops_per_rtt"] = _med([s["lockstep_hops_mean_s"] / t
                                               for s, t in zip(lock, rtt, strict=True)])
            # and against the round trip of processes that work as long before they answer
            r["zenoh_rtt_after_work_us"] = _med(worked) * 1e6
            r["lockstep_hops_per_rtt_after_work"] = _med(
                [s["lockstep_hops_mean_s"] / w for s, w in zip(lock, worked, strict=True)])
    return r


def format_bench(r: dict) -> str:
    lines = [f"machine: {r['machine']}", f"scenario: {r['scenario']}, {r['runs']} runs each, "
             f"interleaved; medians",
             f"Zenoh round trip (2 processes, 64 B)   {r['zenoh_rtt_us']:7.0f} us"]
    for key, rate in (("", "100 Hz"), ("_1khz", "1 kHz")):
        if "lockstep_step_us" + key not in r:
            continue
        lines += [
            f"{rate} loop:",
            f"  lockstep, three processes          {r['lockstep_step_us' + key]:7.0f} us a step"
            f" = {r['lockstep_step_per_rtt' + key]:.1f} round trips,"
            f" {r['lockstep_realtime_factor' + key]:.1f}x real time",
            f"  in-process                         {r['inprocess_step_us' + key]:7.1f} us a step"
            f" = {r['inprocess_step_per_physics' + key]:.1f} x the physics kernel,"
            f" {r['inprocess_realtime_factor' + key]:.0f}x real time",
            f"  physics kernel, one control period {r['physics_step_us' + key]:7.1f} us",
            f"  dropped messages                   {r['dropped_messages' + key]}"]
        lines.append("  lockstep CPU a step                " + ", ".join(
            f"{p} {v:.0f} us" for p, v in r["lockstep_cpu_per_step_us" + key].items())
            + f": the cores {100 * r['lockstep_cores_busy' + key]:.0f} % busy")
    split = r.get("lockstep_split_us", {})
    if split:
        lines.append("100 Hz lockstep step, means: " + ", ".join(
            f"{k.replace('_', ' ')} {v:.0f} us" for k, v in split.items())
            + f" = {r['lockstep_hops_per_rtt']:.1f} round trips")
        lines.append(f"Zenoh round trip after the same work     {r['zenoh_rtt_after_work_us']:7.0f}"
                     f" us (each side busy as long before it answers): the hops are "
                     f"{r['lockstep_hops_per_rtt_after_work']:.1f} of it")
    lines.append(f"arc-sitl run --in-process --no-plot: {r['inprocess_command_s']:.2f} s whole, "
                 f"{r['startup_s']:.2f} s of it outside the flight loop")
    return "\n".join(lines)


# --- what a crash of the recorder loses -------------------------------------------------------


def pids_with(*needles: str) -> list[int]:
    """Processes whose command line contains every needle."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if all(n in cmd for n in needles):
                found.append(int(d.name))
    return found


def wait_for_flight_time(port: int, seconds: float, timeout_s: float = 60.0) -> None:
    """Listen to the plant (on its port) until the flight has lasted ``seconds``."""
    import time

    from bridge.wire import contract as c
    from bridge.wire.zenoh_link import Node, tcp

    with Node("observer", connect=[tcp(port)]) as node:
        samples = node.inbox(c.KEY_SENSORS)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = samples.try_recv()
            if msg is None:
                time.sleep(0.001)
            elif c.unstamp(msg.attachment.to_bytes())[0] >= seconds * 1e9:
                return
    raise TimeoutError("the flight never got going")


def crash_loss(mode: str, at_s: float) -> float:
    """Fly, SIGKILL the recorder ``at_s`` into the flight, and return how much simulated time
    the plant had produced beyond the last message the log still holds [s]."""
    import signal
    import subprocess
    import sys

    from bridge.logs import LogError
    from bridge.tools.info import info
    from bridge.tools.launcher import free_ports
    from bridge.wire.zenoh_link import tcp

    port = free_ports(2)[0]
    with tempfile.TemporaryDirectory() as tmp:
        launcher = subprocess.Popen(
            [sys.executable, "-m", "bridge.tools.cli", "run", "--mode", mode, "--max-time", "60",
             "--port", str(port), "--out", tmp, "--no-plot"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_for_flight_time(port, at_s)
            for pid in pids_with("bridge.node", tcp(port + 1)):
                os.kill(pid, signal.SIGKILL)
            launcher.wait(timeout=60)
        finally:
            if launcher.poll() is None:
                launcher.kill()
        try:
            log_end = info(Path(tmp) / "flight.mcap")["end_s"]
        except LogError:  # the recorder had written nothing out yet: all of it was lost
            log_end = 0.0
        last = (Path(tmp) / "plant-server.log").read_text().split(" at ")[-1]
        return float(last.split(" s")[0]) - log_end


def bench_crash(kills: int = 4) -> dict:
    losses = {}
    for mode in ("lockstep", "realtime"):
        losses[mode] = [crash_loss(mode, 2.0 + 1.37 * k) for k in range(kills)]
    return {"machine": machine(), "crash_loss_s": losses}
