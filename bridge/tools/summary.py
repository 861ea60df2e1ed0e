"""The figures of a flight, computed from its MCAP log alone.

Reading the log rather than trusting the processes means ``summary.json`` describes exactly
what was recorded; ``arc-sitl run`` adds only what a log cannot know (the processes' exit
codes).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from bridge import logs
from bridge.logs import LogError
from bridge.wire import contract as c


def read_log(path: Path) -> dict[str, Any]:
    """Decoded contract messages by topic, message counts by topic, and run metadata. Reads
    a truncated log up to its last complete chunk (``truncated`` says so)."""
    log = logs.read(path)
    topics: dict[str, list[dict]] = {}
    for topic, _t, data in log.messages:
        if topic in c.JSON_TOPICS:
            topics.setdefault(topic, []).append(json.loads(data))
    return {"topics": topics, "counts": log.topic_counts(), "meta": log.metadata.get("run", {}),
            "truncated": not log.complete, "problem": log.problem}


def _report(topics: dict, key: str) -> dict | None:
    reps = topics.get(key)
    return reps[-1] if reps else None


def summarize(path: Path, processes: dict[str, dict] | None = None) -> dict[str, Any]:
    log = read_log(path)
    topics, meta = log["topics"], log["meta"]
    truth = sorted(topics.get(c.KEY_TRUTH, []), key=lambda d: d["seq"])
    control = topics.get(c.KEY_FSW_CONTROL, [])
    plant = _report(topics, c.KEY_PLANT_REPORT)
    fsw = _report(topics, c.KEY_FSW_REPORT)
    bridge = _report(topics, c.KEY_BRIDGE_REPORT)
    if not truth:
        raise LogError(f"{path}: no {c.KEY_TRUTH} messages: not a flight log of this project")

    def nz(v):
        return 0.0 if v is None else v

    rates = [abs(nz(t["roll_rate_rad_s"])) for t in truth]
    apogee = max(truth, key=lambda t: nz(t["altitude_m"]))
    fastest = max(truth, key=lambda t: nz(t["speed_m_s"]))
    qmax = max(truth, key=lambda t: nz(t["qbar_pa"]))
    burnout = next((t for i, t in enumerate(truth)
                    if i and nz(t["thrust_n"]) == 0.0 and nz(truth[i - 1]["thrust_n"]) > 0.0),
                   None)
    faults = [{"t_s": f["t_ns"] * 1e-9, "fault": f"{f['target']}:{f['kind']}",
               "phase": f["phase"]} for f in sorted(topics.get(c.KEY_FAULT, []),
                                                    key=lambda f: f["seq"])]
    reports = [r for r in (plant, fsw, bridge) if r]
    drops: dict[str, int] = {}
    for r in reports:
        for k, v in r["counters"].items():
            if k.startswith("dropped_") and v:
                drops[f"{r['node']}.{k}"] = v
    sim = plant["sim_time_s"] if plant else truth[-1]["t_ns"] * 1e-9
    wall = plant["wall_time_s"] if plant else None
    out: dict[str, Any] = {
        "scenario": meta.get("scenario", ""),
        "log_truncated": log["truncated"],
        "controller": meta.get("controller", ""),
        "mode": meta.get("mode", ""),
        "end_reason": plant["reason"] if plant else "no plant report (log truncated?)",
        "sim_time_s": sim,
        "wall_time_s": wall,
        "realtime_factor": sim / wall if wall else None,
        "control_steps": len(control),
        "max_abs_roll_rate_rad_s": max(rates),
        "final_abs_roll_rate_rad_s": rates[-1],
        "saturated_fraction": (sum(1 for x in control if x["saturated"]) / len(control)
                               if control else 0.0),
        "apogee_m": apogee["altitude_m"],
        "apogee_time_s": apogee["t_ns"] * 1e-9,
        "max_speed_m_s": fastest["speed_m_s"],
        "max_speed_time_s": fastest["t_ns"] * 1e-9,
        "max_qbar_pa": qmax["qbar_pa"],
        "max_qbar_time_s": qmax["t_ns"] * 1e-9,
        "burnout_s": burnout["t_ns"] * 1e-9 if burnout else None,
        "messages": log["counts"],
        "dropped_messages": sum(drops.values()),
        "drops": drops,
        "faults": faults,
    }
    if fsw and "period_error_median_s" in fsw.get("stats", {}):
        st = fsw["stats"]
        out["loop_period_s"] = st["period_s"]
        out["loop_period_error_median_s"] = st["period_error_median_s"]
        out["loop_period_error_p99_s"] = st["period_error_p99_s"]
        out["loop_period_error_max_s"] = st["period_error_max_s"]
        out["missed_deadlines"] = fsw["counters"].get("missed_deadlines", 0)
        out["loop_overruns"] = fsw["counters"].get("overruns", 0)
        out["loop_cycle_time_max_s"] = st.get("cycle_time_max_s")
    out.update(_links(topics, bridge))
    if processes is not None:
        out["processes"] = processes
    return out


def _links(topics: dict, bridge: dict | None) -> dict[str, Any]:
    """Parameter changes, and the MAVLink links' figures from the bridge's report."""
    out: dict[str, Any] = {}
    changes = sorted(topics.get(c.KEY_FSW_PARAM, []), key=lambda d: d["seq"])
    if changes:
        out["param_changes"] = [
            {"t_s": ch["t_ns"] * 1e-9, "step": ch["step"], "name": ch["name"],
             "old": ch["old"], "new": ch["new"], "accepted": ch["accepted"],
             "source": ch["source"], **({"reason": ch["reason"]} if ch["reason"] else {})}
            for ch in changes]
    events = sorted(topics.get(c.KEY_LINK_EVENT, []), key=lambda d: d["seq"])
    if events:
        out["link_events"] = [{"t_s": e["t_ns"] * 1e-9, "link": e["link"], "kind": e["kind"]}
                              for e in events]
    if not bridge:
        return out
    k, st = bridge["counters"], bridge.get("stats", {})
    gcs = {name[4:]: v for name, v in k.items() if name.startswith("gcs_")}
    gcs.update({f"dropped_{name[12:]}": v for name, v in k.items()
                if name.startswith("dropped_gcs_")})
    if gcs:
        out["gcs"] = gcs
    if "hil_samples_sent" in k:
        hil = {name[4:]: v for name, v in k.items() if name.startswith("hil_")}
        hil.update({f"dropped_{name[12:]}": v for name, v in k.items()
                    if name.startswith("dropped_hil_")})
        hil.update({name[4:]: v for name, v in st.items() if name.startswith("hil_")})
        out["hil"] = dict(sorted(hil.items()))
    return out


def table(summary: dict[str, Any]) -> str:
    """The summary as aligned text for the terminal."""
    lines = []
    for k, v in summary.items():
        if isinstance(v, list):
            lines.append(f"{k:28s} {'; '.join(_fmt(x) for x in v) or '-'}")
            continue
        if isinstance(v, dict):
            if not v:
                lines.append(f"{k:28s} -")
                continue
            lines.append(f"{k}:")
            for kk, vv in v.items():
                lines.append(f"  {kk:26s} {_fmt(vv)}")
        else:
            lines.append(f"{k:28s} {_fmt(v)}")
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}={_fmt(x)}" for k, x in v.items())
    return str(v)
