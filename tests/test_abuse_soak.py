"""The long soak, kept out of the default suite (``python -m pytest -m slow
tests/test_abuse_soak.py``): ten minutes of a 1 kHz real-time flight, the memory of every
process sampled from /proc all along. The figures measured are in docs/testing.md."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bridge.tools.bench import pids_with
from bridge.wire import contract as c

from sitl_helpers import ROOT, free_port_pair

pytestmark = [pytest.mark.slow, pytest.mark.integration]

SOAK_S = 600.0
WARM_S = 60.0  # imports, JIT, buffers and the first chunks: the growth is measured after
GROWTH_BOUND_KB = 8 * 1024  # per process, from WARM_S to the end
NEEDLES = {c.NODE_PLANT: "plant_server.node", c.NODE_FSW: "flightsw.node",
           c.NODE_BRIDGE: "bridge.node"}


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


@pytest.mark.timeout(SOAK_S + 300)
def test_ten_minutes_at_1khz_in_real_time_keep_memory_flat_and_drop_nothing(tmp_path):
    port = free_port_pair()
    out = tmp_path / "soak"
    flight = subprocess.Popen(
        [sys.executable, "-m", "bridge.tools.cli", "run", "--scenario", "pendulum",
         "--mode", "realtime", "--set", "timing.imu_rate_hz=1000",
         "--set", "timing.control_rate_hz=1000", "--max-time", str(SOAK_S), "--port", str(port),
         "--out", str(out), "--no-plot"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    samples: dict[str, list[tuple[float, int]]] = {n: [] for n in NEEDLES}
    try:
        pids: dict[str, int] = {}
        deadline = time.monotonic() + 60
        while len(pids) < len(NEEDLES) and time.monotonic() < deadline:
            for node, needle in NEEDLES.items():
                found = pids_with(needle, f"127.0.0.1:{port}")
                if found:
                    pids[node] = found[0]
            time.sleep(0.1)
        assert len(pids) == len(NEEDLES), "the flight's processes never all started"
        t0 = time.monotonic()
        while flight.poll() is None:
            for node, pid in pids.items():
                kb = rss_kb(pid)
                if kb is not None:
                    samples[node].append((time.monotonic() - t0, kb))
            time.sleep(5.0)  # a sampling period; the end is the launcher's exit
        _, err = flight.communicate(timeout=60)
    finally:
        if flight.poll() is None:
            flight.kill()
    assert flight.returncode == 0, err
    s = json.loads((out / "summary.json").read_text())
    growth = {}
    for node, rows in samples.items():
        warm = [kb for t, kb in rows if t >= WARM_S]
        assert len(warm) > 50, node
        growth[node] = (warm[0], warm[-1], max(warm))
    report = {"growth_kb": {n: (last - first, peak) for n, (first, last, peak) in growth.items()},
              "dropped_messages": s["dropped_messages"], "drops": s["drops"],
              **{k: v for k, v in s.items() if k.startswith("loop_")},
              "missed_deadlines": s["missed_deadlines"]}
    (out / "soak.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    assert s["end_reason"] == "max_time" and s["sim_time_s"] == pytest.approx(SOAK_S)
    assert s["loop_period_s"] == 0.001 and s["loop_period_error_median_s"] < 0.001
    for node, (first, last, peak) in growth.items():
        assert peak - first < GROWTH_BOUND_KB, (node, first, last, peak)
    assert s["dropped_messages"] == 0, s["drops"]
