"""``arc-sitl bench --foxglove``: what serving a flight live costs a lockstep flight.

Flies the default scenario three-process lockstep in turns without ``--foxglove``, with it and
no client, and with it and a client subscribed to every channel (one configuration after the
other, ``runs`` rounds, so a machine that gets busier part way slows all three alike), and
reports each one's median realtime factor and the slowdown: the median over the rounds of
each round's wall-time ratio to its flight without serving (a pair flown a few seconds apart,
so the machine's own drift cancels better than between medians).

The client is a WebSocket client of the Foxglove protocol in this process (the ``websockets``
package, of the test extra): it subscribes to each channel as it is advertised and reads
everything until the server closes, as a viewer that keeps up does.
"""

from __future__ import annotations

import json
import statistics
import tempfile
import threading
import time
from pathlib import Path

from bridge.live import DEFAULT_HOST
from bridge.tools.bench import _fly, machine
from bridge.tools.launcher import LaunchError, free_ports

SUBPROTOCOL = "foxglove.sdk.v1"
CONFIGS = ("without", "serving", "serving_to_a_client")


class Subscriber(threading.Thread):
    """Connects to ``port`` as soon as it listens, subscribes to every channel, counts the
    messages until the server closes."""

    def __init__(self, port: int, timeout_s: float = 120.0):
        super().__init__(daemon=True, name="foxglove-client")
        self.port, self.timeout_s = port, timeout_s
        self.messages = 0
        self.channels = 0
        self.error: str | None = None

    def run(self) -> None:
        from websockets.sync.client import connect

        deadline = time.monotonic() + self.timeout_s
        while True:
            try:
                ws = connect(f"ws://{DEFAULT_HOST}:{self.port}", subprotocols=[SUBPROTOCOL],
                             max_size=None, open_timeout=self.timeout_s)
                break
            except OSError as exc:  # not listening yet
                if time.monotonic() > deadline:
                    self.error = f"no server on port {self.port}: {exc}"
                    return
                time.sleep(0.02)
        with ws:
            try:
                for frame in ws:
                    if isinstance(frame, str):
                        self._control(ws, json.loads(frame))
                    elif frame[:1] == b"\x01":  # message data
                        self.messages += 1
            except Exception as exc:  # the server went away without a close frame
                self.error = f"{type(exc).__name__}: {exc}" if self.messages == 0 else None

    def _control(self, ws, msg: dict) -> None:
        if msg.get("op") == "advertise":
            subs = [{"id": ch["id"], "channelId": ch["id"]} for ch in msg["channels"]]
            self.channels += len(subs)
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))


def bench_live(runs: int = 5, scenario: str = "vanguard", progress: bool = False) -> dict:
    try:
        import websockets  # noqa: F401
    except ImportError:
        raise LaunchError("bench --foxglove: its client needs the websockets package "
                          "(pip install -e '.[test]')") from None
    from bridge.tools.progress import bar

    factors: dict[str, list[float]] = {k: [] for k in CONFIGS}
    received: list[int] = []
    with (tempfile.TemporaryDirectory() as tmp,
          bar(len(CONFIGS) * runs, "bench", "flight", progress) as done):
        for i in range(runs):
            for label in CONFIGS:
                port = None if label == "without" else free_ports(2)[0]
                client = Subscriber(port) if label == "serving_to_a_client" else None
                if client is not None:
                    client.start()
                s = _fly(scenario, False, Path(tmp) / f"{label}-{i}",
                         ["--foxglove", str(port)] if port is not None else [])
                if client is not None:
                    client.join(timeout=30)
                    if client.error or client.messages == 0:
                        raise LaunchError(f"bench --foxglove: the client received nothing "
                                          f"({client.error or 'no message'})")
                    received.append(client.messages)
                factors[label].append(s["realtime_factor"])
                done.update()
    base = statistics.median(factors["without"])
    result: dict = {"machine": machine(), "scenario": scenario, "runs": runs}
    for label in CONFIGS:
        med = statistics.median(factors[label])
        result[label] = {"realtime_factor_median": med,
                         "realtime_factor_min": min(factors[label]),
                         "realtime_factor_max": max(factors[label]),
                         "slowdown_vs_without": base / med - 1.0,
                         "slowdown_paired_median": statistics.median(
                             w / x - 1.0 for w, x in zip(factors["without"], factors[label],
                                                         strict=True))}
    result["serving_to_a_client"]["messages_received_median"] = statistics.median(received)
    return result


def format_bench_live(r: dict) -> str:
    lines = [f"machine: {r['machine']}",
             f"scenario: {r['scenario']}, three processes, lockstep, {r['runs']} runs each"]
    for label in CONFIGS:
        x = r[label]
        line = (f"{label.replace('_', ' '):20s} realtime factor median "
                f"{x['realtime_factor_median']:5.1f}x (min {x['realtime_factor_min']:.1f}, "
                f"max {x['realtime_factor_max']:.1f})")
        if label != "without":
            line += (f", {100 * x['slowdown_paired_median']:+.1f} % wall time (paired; "
                     f"{100 * x['slowdown_vs_without']:+.1f} % between medians)")
        if "messages_received_median" in x:
            line += f", {x['messages_received_median']:.0f} messages received"
        lines.append(line)
    return "\n".join(lines)
