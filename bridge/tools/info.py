"""``arc-sitl info LOG.mcap``: what is in a log, like ``mcap info``, plus the checks that
matter here: sequence gaps per stream and whether the file was cut short."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from bridge import logs
from bridge.wire import contract as c
from bridge.wire.ingress import Decoder


def info(path: Path) -> dict[str, Any]:
    log = logs.read(path)
    times = [t for _, t, _ in log.messages]
    channels = []
    for ch in sorted(log.channels.values(), key=lambda ch: ch.topic):
        schema = log.schemas.get(ch.schema_id)
        channels.append({
            "topic": ch.topic,
            "encoding": ch.message_encoding,
            "schema": schema.name if schema else "",
            "schema_encoding": schema.encoding if schema else "",
            "messages": 0,
        })
    counts = log.topic_counts()
    for ch in channels:
        ch["messages"] = counts.get(ch["topic"], 0)
    gaps: dict[str, int] = {}
    samples = sorted({t for t, _, _ in log.messages
                      if t.startswith(c.KEY_SENSOR_PREFIX + "/") and t != c.KEY_TICK})
    for topic in (*samples, c.KEY_TRUTH, c.KEY_FSW_CONTROL):
        # every stream's messages count up by one: the common field, whatever the message
        seqs = sorted(c.ClockTick.decode(d).seq for _, _, d in log.by_topic(topic))
        missing = sum(b - a - 1 for a, b in zip(seqs, seqs[1:], strict=False) if b > a + 1)
        if missing:
            gaps[topic] = missing
    dec = Decoder()
    for _, _, raw in log.by_topic(c.KEY_FSW_MAVLINK):
        dec.feed(raw)
    if dec.stats.seq_gaps or dec.stats.bad_frames:
        gaps[f"{c.KEY_FSW_MAVLINK} (MAVLink seq)"] = dec.stats.seq_gaps
        gaps[f"{c.KEY_FSW_MAVLINK} (bad frames)"] = dec.stats.bad_frames
    changes = sorted((json.loads(d) for _, _, d in log.by_topic(c.KEY_FSW_PARAM)),
                     key=lambda d: d["seq"])
    events = sorted((json.loads(d) for _, _, d in log.by_topic(c.KEY_LINK_EVENT)),
                    key=lambda d: d["seq"])
    return {
        "file": str(path),
        "param_changes": changes,
        "link_events": events,
        "complete": log.complete,
        "truncated": not log.complete,
        "problem": log.problem,
        "messages": len(log.messages),
        "start_s": min(times) * 1e-9 if times else None,
        "end_s": max(times) * 1e-9 if times else None,
        "channels": channels,
        "attachments": [a.name for a in log.attachments],
        "metadata": log.metadata,
        "sequence_gaps": gaps,
    }


def format_info(r: dict[str, Any]) -> str:
    lines = [f"file:        {r['file']}"]
    if r["truncated"]:
        lines.append(f"status:      TRUNCATED ({r['problem'] or 'no footer'}); recovered "
                     f"{r['messages']} messages up to the last complete chunk")
    else:
        lines.append("status:      complete")
    if r["start_s"] is not None:
        lines.append(f"time span:   {r['start_s']:.3f} s to {r['end_s']:.3f} s "
                     f"({r['end_s'] - r['start_s']:.3f} s)")
    lines.append(f"messages:    {r['messages']}")
    lines.append("channels:")
    for ch in r["channels"]:
        schema = f"{ch['schema']} [{ch['schema_encoding']}]" if ch["schema_encoding"] else "-"
        lines.append(f"  {ch['topic']:34s} {ch['messages']:7d} msgs  {ch['encoding']:9s} {schema}")
    if r["attachments"]:
        lines.append(f"attachments: {', '.join(r['attachments'])}")
    for name, meta in r["metadata"].items():
        lines.append(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in meta.items()))
    for ch in r.get("param_changes", []):
        lines.append(f"param:       t = {ch['t_ns'] * 1e-9:.3f} s (step {ch['step']}) "
                     f"{ch['name']} {_num(ch['old'])} -> {_num(ch['new'])}"
                     + ("" if ch["accepted"] else f", refused: {ch['reason']}")
                     + f" ({ch['source']})")
    for ev in r.get("link_events", []):
        lines.append(f"link:        t = {ev['t_ns'] * 1e-9:.3f} s {ev['link']} {ev['kind']}")
    gaps = r["sequence_gaps"]
    lines.append("sequence gaps: " + (", ".join(f"{k}: {v}" for k, v in gaps.items())
                                      if gaps else "none"))
    return "\n".join(lines)


def _num(x) -> str:
    return "nan" if x is None else f"{x:g}"
