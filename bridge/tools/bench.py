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


def _fly(scenario: str, in_process: bool, out: Path) -> dict:
    """One ``arc-sitl run`` as a user starts it, in a fresh process: a figure measured inside
    a long-lived process that has already flown (and read back) other flights is lower."""
    import json
    import subprocess
    import sys

    from bridge.tools.launcher import LaunchError

    cmd = [sys.executable, "-m", "bridge.tools.cli", "run", "--scenario", scenario, "--no-plot",
           "--out", str(out)] + (["--in-process"] if in_process else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if proc.returncode != 0:
        raise LaunchError(proc.stderr.strip() or f"arc-sitl run exited {proc.returncode}")
    return json.loads((out / "summary.json").read_text())


def bench(runs: int = 5, scenario: str = "vanguard", progress: bool = False) -> dict:
    from bridge.tools.progress import bar

    results: dict = {"machine": machine(), "scenario": scenario, "runs": runs}
    with (tempfile.TemporaryDirectory() as tmp,
          bar(2 * runs, "bench", "flight", progress) as done):
        for label, in_process in (("three_process_lockstep", False), ("in_process", True)):
            factors, per_step, dropped = [], [], 0
            for i in range(runs):
                s = _fly(scenario, in_process, Path(tmp) / f"{label}-{i}")
                done.update()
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

    port = free_ports(1)[0]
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
