"""Monte Carlo campaigns: the campaign file, the dispersed values, the flight a worker flies,
the results store and the report (docs/campaigns.md). The Dask clusters themselves, local and
remote, are in ``test_campaign_cluster.py``."""

from __future__ import annotations

from bridge.tools import inprocess, summary
from bridge.wire import scenario as scn

MACHINE_FIELDS = ("wall_time_s", "realtime_factor")  # the machine's speed, not the flight's


def _without(d: dict, keys=MACHINE_FIELDS) -> dict:
    return {k: v for k, v in d.items() if k not in keys}


def test_a_flight_kept_in_memory_summarises_as_its_log_does(tmp_path):
    sc = scn.load("vanguard", ["timing.max_time_s=6.0", "sensors.gyro.bias=0.04"])
    meta = {"scenario": sc.name, "controller": "pi-vanguard-scheduled"}
    inprocess.fly(sc, tmp_path / "f.mcap", "pi-vanguard-scheduled", meta)
    from_log = summary.summarize(tmp_path / "f.mcap")
    from_memory = summary.summarize(inprocess.fly_in_memory(sc, "pi-vanguard-scheduled", meta))
    assert _without(from_memory) == _without(from_log)
    assert from_memory["control_steps"] == 600 and from_memory["messages"]
