"""``arc-sitl replay LOG.mcap --publish``: put a recorded flight back on its Zenoh keys.

Every recorded message (or those under the ``--only`` key prefixes) is published on the key it
was recorded from, in recorded order, with the attachment a live node would have given it, so
a flight software process, the bridge, or a ground station behind the bridge sees the flight
as if it were live. ``speed`` 1 keeps the recorded pace, 10 is ten times faster, 0 is as fast
as the subscribers accept (publishers block when a subscriber's queue is full, so nothing is
dropped).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from bridge import logs
from bridge.wire import contract as c
from bridge.wire.zenoh_link import Node

REPLAY_NODE = "arc-replay"


def messages(path: Path, only: list[str] | None = None) -> list[tuple[str, int, bytes, bytes]]:
    """(key, t_ns, payload, attachment) to publish, in recorded order."""
    log = logs.read(path)
    json_topics = {ch.topic for ch in log.channels.values() if ch.message_encoding == "json"}
    out = []
    raw_seq = 0
    for topic, t_ns, data in log.messages:
        if not topic.startswith(c.KEY_ROOT + "/"):
            continue  # decoded copies for viewers (mavlink/...), not traffic
        if only and not any(topic == p or topic.startswith(p.rstrip("/") + "/") for p in only):
            continue
        if topic in json_topics:
            d = json.loads(data)
            att = c.stamp(d.get("t_ns", t_ns), d.get("seq", 0))
        else:
            att = c.stamp(t_ns, raw_seq)
            raw_seq += 1
        out.append((topic, t_ns, data, att))
    return out


def publish(path: Path, listen: list[str], connect: list[str], speed: float = 1.0,
            only: list[str] | None = None, wait_for: list[str] | None = None,
            startup_timeout_s: float = 30.0, zenoh_config: Path | None = None) -> int:
    """Publish the log; returns how many messages went out. ``zenoh_config``: the session's
    Zenoh configuration, e.g. an identity of a secured flight (``arc-sitl secrets``)."""
    todo = messages(path, only)
    with Node(REPLAY_NODE, listen, connect, zenoh_config) as node:
        node.announce()
        node.wait_for(wait_for or [], startup_timeout_s)
        pubs = {}
        t0_wall = time.perf_counter()
        t0_sim = todo[0][1] if todo else 0
        for key, t_ns, data, att in todo:
            if speed > 0:
                due = t0_wall + (t_ns - t0_sim) * 1e-9 / speed
                delay = due - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = node.publisher(key)
            pub.put(data, attachment=att)
        time.sleep(0.2)  # let the last messages leave before the session closes
    return len(todo)
