"""``arc-sitl pty-link``: two pseudo-terminals joined like a serial cable, for hardware in the
loop without hardware (what ``socat -d -d pty,raw,echo=0 pty,raw,echo=0`` gives, plus a baud
rate).

A pseudo-terminal ignores baud rates: bytes cross it as fast as they are written. A real UART
takes 10 bit times per byte (8N1), and that time is part of a HIL loop's latency, so the relay
can throttle each direction to a baud rate: a chunk read at time t is delivered when the line
would have finished sending it, ``max(t, line free) + 10 * len / baud``, and nothing more is
read from that side until then, so a writer that outpaces the line backs up as it would on a
real port. ``--baud 0`` relays as fast as it can.

The first line on stdout is the two device paths, ``A B``; with ``--link-a``/``--link-b`` they
are also made available as symbolic links. It runs until SIGINT/SIGTERM or, with
``--idle-exit S``, until nothing has crossed for S seconds after the first byte did, and then
prints what it relayed.
"""

from __future__ import annotations

import argparse
import errno
import os
import select
import signal
import sys
import threading
import time
import tty
from dataclasses import dataclass, field

CHUNK = 256  # bytes read at once; delivered whole, when their last bit would have arrived


@dataclass
class _Direction:
    src: int
    dst: int
    pending: bytearray = field(default_factory=bytearray)
    deliver_at: float = 0.0
    line_free_at: float = 0.0
    bytes: int = 0
    overrun: int = 0  # bytes dropped because the receiving side's buffer was full
    max_backlog_s: float = 0.0  # how far behind the wall clock the line got


class PtyLink:
    def __init__(self, baud: int = 230400):
        if baud < 0:
            raise ValueError(f"baud must be 0 (no limit) or positive, got {baud}")
        self.baud = baud
        self.ma, self.sa = os.openpty()
        self.mb, self.sb = os.openpty()
        for fd in (self.sa, self.sb):  # no echo, no line discipline: a byte pipe
            tty.setraw(fd)
        for fd in (self.ma, self.mb):
            os.set_blocking(fd, False)
        # The relay keeps each slave open itself, so a side that is not open yet (or was
        # closed and reopened) does not make the other side's reads fail.
        self.names = (os.ttyname(self.sa), os.ttyname(self.sb))
        self.dirs = (_Direction(self.ma, self.mb), _Direction(self.mb, self.ma))
        self.stop = threading.Event()
        self.links: list[str] = []

    def link(self, path: str, which: int) -> None:
        if os.path.islink(path):
            os.unlink(path)
        os.symlink(self.names[which], path)
        self.links.append(path)

    def _wire_time(self, n: int) -> float:
        return 10.0 * n / self.baud if self.baud else 0.0

    def run(self, idle_exit_s: float = 0.0) -> None:
        last_data = None
        while not self.stop.is_set():
            now = time.monotonic()
            for d in self.dirs:
                if d.pending and now >= d.deliver_at:
                    try:
                        n = os.write(d.dst, d.pending)
                    except BlockingIOError:
                        n = 0
                    except OSError as exc:
                        if exc.errno != errno.EIO:
                            raise
                        n = len(d.pending)  # nobody there: the bytes are gone, as on a cable
                    d.overrun += len(d.pending) - n  # the receiver's buffer is full: lost
                    d.pending.clear()
            waits = [d.deliver_at - now for d in self.dirs if d.pending]
            timeout = max(0.0, min(waits)) if waits else 0.1
            readable = [d.src for d in self.dirs if not d.pending]
            try:
                ready, _, _ = select.select(readable, [], [], timeout)
            except InterruptedError:
                continue
            now = time.monotonic()
            for d in self.dirs:
                if d.src not in ready:
                    continue
                try:
                    chunk = os.read(d.src, CHUNK)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError as exc:
                    if exc.errno == errno.EIO:
                        continue
                    raise
                if not chunk:
                    continue
                start = max(now, d.line_free_at)
                d.max_backlog_s = max(d.max_backlog_s, start - now)
                d.deliver_at = d.line_free_at = start + self._wire_time(len(chunk))
                d.pending += chunk
                d.bytes += len(chunk)
                last_data = now
            if idle_exit_s and last_data is not None and now - last_data > idle_exit_s:
                return

    def close(self) -> None:
        for path in self.links:
            try:
                os.unlink(path)
            except OSError:
                pass
        for fd in (self.ma, self.mb, self.sa, self.sb):
            try:
                os.close(fd)
            except OSError:
                pass

    def report(self) -> str:
        ab, ba = self.dirs
        return (f"pty-link: relayed {ab.bytes} bytes A->B and {ba.bytes} bytes B->A at "
                f"{self.baud or 'unlimited'} baud; largest backlog {ab.max_backlog_s * 1e3:.1f}"
                f" ms A->B, {ba.max_backlog_s * 1e3:.1f} ms B->A; overrun (dropped at a full "
                f"receiver) {ab.overrun} bytes A->B, {ba.overrun} bytes B->A")


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--baud", type=int, default=230400,
                   help="throttle each direction to this baud rate, 8N1 (default 230400; "
                        "0: no limit)")
    p.add_argument("--link-a", default=None, metavar="PATH",
                   help="also make side A available as this symbolic link")
    p.add_argument("--link-b", default=None, metavar="PATH", help="the same for side B")
    p.add_argument("--idle-exit", type=float, default=0.0, metavar="S",
                   help="exit when nothing has crossed for S seconds after the first byte "
                        "did (default 0: run until interrupted)")


def run_from_args(args: argparse.Namespace) -> int:
    try:
        link = PtyLink(args.baud)
        if args.link_a:
            link.link(args.link_a, 0)
        if args.link_b:
            link.link(args.link_b, 1)
    except (ValueError, OSError) as exc:
        print(f"pty-link: {exc}", file=sys.stderr)
        return 2
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: link.stop.set())
    print(f"{link.names[0]} {link.names[1]}", flush=True)
    print(f"pty-link: {link.names[0]} <-> {link.names[1]} at "
          f"{args.baud or 'unlimited'} baud", file=sys.stderr, flush=True)
    try:
        link.run(args.idle_exit)
    finally:
        print(link.report(), file=sys.stderr, flush=True)
        link.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="pty-link", description=__doc__.splitlines()[0])
    add_args(p)
    return run_from_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
