"""A Zenoh round trip between two Python processes, on the nodes' own transport settings: the
floor under a lockstep control step (``arc-sitl bench`` reports a step as so many of these).

The echo side is a second process (``python -m bridge.tools.pingpong --echo PORT``): a FIFO
inbox read with a blocking ``recv()`` and an express publisher, as the plant and the flight
software use them. The measuring side puts a payload, waits for it to come back, and keeps
the time of each round trip.

A loop's processes do not answer at once: each works before it sends, and its peer waits that
long. ``work_s`` makes each side busy (``spin``) for as long before it sends, and each time is
then the round trip less the echo's work: the two hops of such a loop. A machine whose idle
CPUs halt wakes a process that waited a few hundred microseconds much more slowly than one that
waited less (``docs/speed.md``), so this is the transport's floor under a lockstep step.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

PING, PONG = "arc/bench/ping", "arc/bench/pong"


def spin(seconds: float) -> None:
    """Keep this thread busy for ``seconds``, as a loop's step would (a sleep lets the CPU
    idle)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def echo(port: int, work_s: float = 0.0) -> int:
    from bridge.wire.zenoh_link import Node, tcp

    with Node("bench-echo", connect=[tcp(port)]) as node:
        inbox = node.inbox(PING)
        pub = node.publisher(PONG)
        node.announce()
        while True:
            payload = inbox.recv().payload.to_bytes()
            if payload == b"end":
                return 0
            if work_s:
                spin(work_s)
            pub.put(payload)


def round_trips(n: int = 2000, size: int = 64, warmup: int = 200,
                work_s: tuple[float, float] = (0.0, 0.0)) -> list[float]:
    """``n`` round trips of a ``size``-byte payload [s each], after ``warmup`` unmeasured.
    With ``work_s`` (this side's, the echo's [s]) each side works that long before it sends,
    and each time is the round trip less the echo's work."""
    from bridge.tools.launcher import free_ports
    from bridge.wire.zenoh_link import Node, tcp

    (port,) = free_ports(1)
    with Node("bench", listen=[tcp(port)]) as node:
        inbox = node.inbox(PONG)
        pub = node.publisher(PING)
        mine, theirs = work_s
        peer = subprocess.Popen([sys.executable, "-m", "bridge.tools.pingpong", "--echo",
                                 str(port), "--work-us", repr(theirs * 1e6)])
        try:
            node.wait_for(["bench-echo"], 30.0)
            payload = bytes(size)
            times = []
            for k in range(warmup + n):
                if mine:
                    spin(mine)
                t0 = time.perf_counter()
                pub.put(payload)
                inbox.recv()
                if k >= warmup:
                    times.append(time.perf_counter() - t0 - theirs)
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
    ap.add_argument("--work-us", type=float, nargs="+", default=[0.0], metavar="US",
                    help="each side works this long before it sends (one value: both; two: "
                         "this side, the echo)")
    args = ap.parse_args(argv)
    if args.echo:
        return echo(args.echo, args.work_us[0] * 1e-6)
    if len(args.work_us) > 2:
        ap.error("--work-us takes one or two values")
    mine, theirs = (args.work_us * 2)[:2]
    t = round_trips(args.n, args.size, work_s=(mine * 1e-6, theirs * 1e-6))
    after = f", after {mine:g} and {theirs:g} us of work" if mine or theirs else ""
    print(f"{statistics.median(t) * 1e6:.0f} us median round trip, "
          f"p99 {sorted(t)[int(0.99 * (len(t) - 1))] * 1e6:.0f} us, {args.size} B{after}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
