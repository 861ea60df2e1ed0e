"""A Zenoh round trip between two Python processes, on the nodes' own transport settings: the
floor under a lockstep control step (``arc-sitl bench`` reports a step as so many of these).

The echo side is a second process (``python -m bridge.tools.pingpong --echo PORT``): a FIFO
inbox read with a blocking ``recv()`` and an express publisher, as the plant and the flight
software use them. The measuring side puts a payload, waits for it to come back, and keeps
the time of each round trip.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

PING, PONG = "arc/bench/ping", "arc/bench/pong"


def echo(port: int) -> int:
    from bridge.wire.zenoh_link import Node, tcp

    with Node("bench-echo", connect=[tcp(port)]) as node:
        inbox = node.inbox(PING)
        pub = node.publisher(PONG)
        node.announce()
        while True:
            payload = inbox.recv().payload.to_bytes()
            if payload == b"end":
                return 0
            pub.put(payload)


def round_trips(n: int = 2000, size: int = 64, warmup: int = 200) -> list[float]:
    """``n`` round trips of a ``size``-byte payload [s each], after ``warmup`` unmeasured."""
    from bridge.tools.launcher import free_ports
    from bridge.wire.zenoh_link import Node, tcp

    (port,) = free_ports(1)
    with Node("bench", listen=[tcp(port)]) as node:
        inbox = node.inbox(PONG)
        pub = node.publisher(PING)
        peer = subprocess.Popen([sys.executable, "-m", "bridge.tools.pingpong", "--echo",
                                 str(port)])
        try:
            node.wait_for(["bench-echo"], 30.0)
            payload = bytes(size)
            times = []
            for k in range(warmup + n):
                t0 = time.perf_counter()
                pub.put(payload)
                inbox.recv()
                if k >= warmup:
                    times.append(time.perf_counter() - t0)
            pub.put(b"end")
            peer.wait(timeout=10)
        finally:
            if peer.poll() is None:
                peer.kill()
    return times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--echo", type=int, metavar="PORT", help="be the echo side")
    ap.add_argument("-n", type=int, default=2000)
    ap.add_argument("--size", type=int, default=64)
    args = ap.parse_args(argv)
    if args.echo:
        return echo(args.echo)
    t = round_trips(args.n, args.size)
    print(f"{statistics.median(t) * 1e6:.0f} us median round trip, "
          f"p99 {sorted(t)[int(0.99 * (len(t) - 1))] * 1e6:.0f} us, {args.size} B")
    return 0


if __name__ == "__main__":
    sys.exit(main())
