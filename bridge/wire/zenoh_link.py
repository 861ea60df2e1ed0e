"""Zenoh plumbing shared by the three processes.

- ``session_config``: peer mode, no multicast or gossip scouting, explicit TCP endpoints. The
  launcher gives each process its own listen port and the ports of the processes it connects
  to, so nothing is discovered and nothing leaves loopback.
  ``--zenoh-config FILE`` (Zenoh's own JSON5) is read first and the node's settings are put on
  top: its mode, scouting off, the connect retry, and the endpoints of ``--listen`` and
  ``--connect``. So the file sets every other Zenoh option (TLS, authentication, access
  control, buffers, ...), and no file can make a node discover peers on its own or move it off
  the endpoints its run was wired with (a run's ports are chosen when it starts).
- ``Node``: one process's session with its liveliness token, the peers it watches, and a way to
  wake its own blocking inbox. Inboxes are FIFO channel subscribers read with a blocking
  ``recv()``: that is the cheapest hand-off zenoh-python has (a Python callback per sample
  costs far more), but it has no timeout. Every event that must interrupt a wait (a peer's
  token vanishing, a signal, a watchdog) therefore puts an empty payload on the inbox's own key
  with ``Locality.SESSION_LOCAL``, which reaches only this process.
"""

from __future__ import annotations

import json
import os
import re
import signal
import threading
import time
from collections.abc import Callable, Iterable

import zenoh

from bridge.wire.contract import KEY_ALIVE_PREFIX, alive_key

WAKE = b""  # the payload of a local wake-up; no real message is empty


class LinkError(RuntimeError):
    """Zenoh could not be set up (port in use, bad endpoint, peer never came)."""


def _zenoh_message(exc: Exception) -> str:
    """Zenoh's error text without the Rust source location it ends with."""
    return re.sub(r"(\s+at \S+\.rs:\d+\.?)+\s*$", "", str(exc)).strip()


DATA_QUEUE_KEY = "transport/link/tx/queue/size/data"  # the priority our publishers use
DEFAULT_DATA_QUEUE = 2  # Zenoh's default, in batches
DATA_QUEUE_BATCHES = 16  # Zenoh's largest


def session_config(listen: Iterable[str] = (), connect: Iterable[str] = (),
                   file: str | os.PathLike | None = None) -> zenoh.Config:
    """The session's configuration: ``file`` (Zenoh JSON5) if given, the node's settings on
    top (the endpoints are always the command line's, so a node given none listens nowhere)."""
    if file is None:
        conf = zenoh.Config()
    else:
        try:
            conf = zenoh.Config.from_file(str(file))
        except zenoh.ZError as exc:
            raise LinkError(f"--zenoh-config {file}: {_zenoh_message(exc)}") from None
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # Keep retrying a peer that is not up yet instead of failing the open.
    conf.insert_json5("connect/timeout_ms", "-1")
    conf.insert_json5("connect/exit_on_failure", "false")
    conf.insert_json5(
        "connect/retry",
        '{"period_init_ms": 20, "period_max_ms": 200, "period_increase_factor": 2}',
    )
    # An express message is a batch of its own, and Zenoh queues 2 batches per priority: a
    # real-time publisher whose own transmit thread is kept off the CPU for a millisecond
    # (Zenoh's wait before a drop) loses the third message. Zenoh's largest queue takes the
    # scheduler's hiccups instead; a file that sets its own size keeps it.
    if conf.get_json(DATA_QUEUE_KEY) == str(DEFAULT_DATA_QUEUE):
        conf.insert_json5(DATA_QUEUE_KEY, str(DATA_QUEUE_BATCHES))
    return conf


def tcp(port: int, host: str = "127.0.0.1") -> str:
    return f"tcp/{host}:{port}"


class Node:
    """A process's Zenoh session. Use as a context manager so the session is always closed
    (an open session keeps the process alive after ``main`` returns)."""

    def __init__(self, name: str, listen: Iterable[str] = (), connect: Iterable[str] = (),
                 config_file: str | os.PathLike | None = None):
        self.name = name
        listen = list(listen)
        try:
            self.session = zenoh.open(session_config(listen, connect, config_file))
        except LinkError as exc:
            raise LinkError(f"{name}: {exc}") from None
        except zenoh.ZError as exc:
            raise LinkError(f"{name}: cannot open Zenoh session on {listen or connect}: "
                            f"{_zenoh_message(exc)}") from None
        self._token = None
        self._watch = None
        self._alive: set[str] = set()
        self._alive_cv = threading.Condition()
        self._interrupted: str | None = None
        self._on_lost: list[Callable[[str], None]] = []
        try:
            self._peer_watch = self.session.liveliness().declare_subscriber(
                f"{KEY_ALIVE_PREFIX}/*", self._on_liveliness, history=True
            )
        except zenoh.ZError as exc:
            self.session.close()
            raise LinkError(f"{name}: cannot watch peers: {exc}") from None

    # --- liveliness --------------------------------------------------------------------------

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        peer = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._alive_cv:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(peer)
            else:
                self._alive.discard(peer)
            self._alive_cv.notify_all()
        if sample.kind != zenoh.SampleKind.PUT:
            for fn in self._on_lost:
                fn(peer)

    def announce(self) -> None:
        """Declare this node alive. Call after its subscribers are declared: a peer that sees
        the token also sees those subscriptions (declarations travel in order)."""
        self._token = self.session.liveliness().declare_token(alive_key(self.name))

    def interrupt(self, why: str) -> None:
        """Stop waiting for peers to come (a signal came): ``wait_for`` raises. ``wait_gone``
        still waits its bounded time for them to leave, so a last report reaches them."""
        with self._alive_cv:
            self._interrupted = why
            self._alive_cv.notify_all()

    def wait_for(self, peers: Iterable[str], timeout_s: float) -> None:
        peers = set(peers)
        deadline = time.monotonic() + timeout_s
        with self._alive_cv:
            while not peers <= self._alive:
                missing = ", ".join(sorted(peers - self._alive))
                if self._interrupted is not None:
                    raise LinkError(f"{self.name}: {self._interrupted} while waiting for "
                                    f"{missing}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LinkError(f"{self.name}: no sign of {missing} after {timeout_s:.0f} s")
                self._alive_cv.wait(left)

    def wait_gone(self, peers: Iterable[str], timeout_s: float) -> bool:
        """Wait until none of ``peers`` is alive any more; False on time-out."""
        peers = set(peers)
        deadline = time.monotonic() + timeout_s
        with self._alive_cv:
            while peers & self._alive:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._alive_cv.wait(left)
        return True

    def on_peer_lost(self, fn: Callable[[str], None]) -> None:
        self._on_lost.append(fn)

    # --- data ----------------------------------------------------------------------------------

    def inbox(self, key: str, capacity: int = 4096):
        return self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))

    def publisher(self, key: str, never_block: bool = False):
        """An express publisher. By default a full transmit queue blocks the put, so lockstep
        loses nothing; ``never_block`` drops instead, for a real-time loop that must not wait
        on I/O (a drop there shows as a sequence gap at the receiver)."""
        cc = zenoh.CongestionControl.DROP if never_block else zenoh.CongestionControl.BLOCK
        return self.session.declare_publisher(key, express=True, congestion_control=cc)

    def wake(self, key: str) -> None:
        """Unblock this process's own ``recv()`` on ``key``."""
        if not self.session.is_closed():
            try:
                self.session.put(key, WAKE, allowed_destination=zenoh.Locality.SESSION_LOCAL)
            except zenoh.ZError:  # closed in the meantime (a peer lost while we close)
                pass

    def close(self) -> None:
        if not self.session.is_closed():
            if self._token is not None:
                self._token.undeclare()
            self.session.close()

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Watchdog:
    """Calls ``on_expire`` (from its own thread) once when ``kick`` has not been called for
    ``timeout_s``. ``kick`` is one attribute store, cheap enough for every loop cycle."""

    def __init__(self, timeout_s: float, on_expire: Callable[[], None]):
        self.timeout_s = timeout_s
        self.last = time.monotonic()
        self._stop = threading.Event()
        self._fn = on_expire
        self._thread = threading.Thread(target=self._run, daemon=True, name="watchdog")
        self._thread.start()

    def kick(self) -> None:
        self.last = time.monotonic()

    def _run(self) -> None:
        period = min(0.1, self.timeout_s / 4)
        while not self._stop.wait(period):
            if time.monotonic() - self.last > self.timeout_s:
                self._fn()
                return

    def stop(self) -> None:
        self._stop.set()


class Signals:
    """SIGINT/SIGTERM handled by a thread of their own.

    The main thread spends its life inside zenoh's blocking ``recv()``, where Python signal
    handlers never run; so the signals are blocked in every thread (call ``Signals.block()``
    first thing in ``main``, before zenoh starts its threads) and one thread takes them with
    ``sigwait`` and runs the callback."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    @classmethod
    def block(cls) -> None:
        signal.pthread_sigmask(signal.SIG_BLOCK, cls.SIGNALS)

    def __init__(self, on_signal: Callable[[int], None]):
        self._fn = on_signal
        threading.Thread(target=self._run, daemon=True, name="signals").start()

    def _run(self) -> None:
        sig = signal.sigwait(self.SIGNALS)
        self._fn(sig)


def pid() -> int:
    return os.getpid()


def add_link_args(parser) -> None:
    """The command-line options every process shares."""
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint of a peer to connect to (repeatable)")
    parser.add_argument("--wait-for", action="append", default=[], metavar="NODE",
                        help="do not start until this node is up (repeatable)")
    parser.add_argument("--startup-timeout", type=float, default=30.0, metavar="S",
                        help="how long to wait for the nodes of --wait-for [s]")
    parser.add_argument("--zenoh-config", default=None, metavar="FILE",
                        help="Zenoh configuration (JSON5) to start from, e.g. the TLS, "
                             "authentication and access control of a secured flight "
                             "(arc-sitl secrets); the node's mode, scouting (off) and "
                             "--listen/--connect endpoints are applied on top")
