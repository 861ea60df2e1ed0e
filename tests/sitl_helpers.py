"""Shared helpers: run the real command line in a subprocess, read real MCAP logs."""

from __future__ import annotations

import itertools
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader

from bridge.tools.launcher import ephemeral_low, port_free

ROOT = Path(__file__).resolve().parent.parent


def arc_sitl(*args: str, timeout: float = 300.0, env: dict | None = None
             ) -> subprocess.CompletedProcess:
    """Run ``arc-sitl`` as a user would, as its own process (``env``: variables to set)."""
    return subprocess.run([sys.executable, "-m", "bridge.tools.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, stdin=subprocess.DEVNULL,
                          env={**os.environ, **env} if env else None)


def fresh_python(code: str, *args: str, env: dict | None = None) -> str:
    """Run ``code`` in a fresh Python process in the repository (this one may have imported or
    compiled what the code must show it does without); its stdout, once it has exited 0."""
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=300, cwd=ROOT, stdin=subprocess.DEVNULL,
                          env={**os.environ, **env} if env else None)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def pty_link(baud: int = 230400) -> tuple[subprocess.Popen, str, str]:
    """``arc-sitl pty-link``: a relay between two pseudo-terminals, a serial cable for HIL
    without hardware; (its process, one end, the other)."""
    proc = subprocess.Popen([sys.executable, "-m", "bridge.tools.cli", "pty-link", "--baud",
                             str(baud)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    a, b = proc.stdout.readline().split()
    return proc, a, b


def stop_link(link: subprocess.Popen) -> str:
    """Stop the relay once both ends are done with it (not after a silence, which a loaded
    machine can make at any time); returns its report."""
    link.terminate()
    _, err = link.communicate(timeout=30)
    assert link.returncode == 0, err
    return err


SPAN = 10  # the ports a test may use from its base: P (plant), P+1 (flight software), ... P+9


def _worker_bases() -> itertools.cycle[int]:
    """Base ports for this pytest process, SPAN apart, from its own block of the lower half of
    the ports below the kernel's ephemeral range. A port the kernel hands out can be taken by
    any process's outgoing connection between the moment a test chose it and the moment its
    flight binds it (a flight once failed "Address already in use" so); the kernel never hands
    these out, the flights that choose their own ports take them from the upper half
    (``launcher.free_ports``), and each xdist worker has a block of its own."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    index = int(worker[2:]) if worker[2:].isdigit() else 0
    count = max(int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1), index + 1)
    half = ephemeral_low() // 2
    size = (half - 1024) // count
    top = half - size * index
    return itertools.cycle(range(top - size, top - SPAN + 1, SPAN))


_BASES = _worker_bases()


def _free(port: int) -> bool:
    """Nothing listens on ``port``, TCP (the launcher's own check) or UDP."""
    if not port_free(port):
        return False
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def own_ports(n: int = 2) -> list[int]:
    """``n`` (at most SPAN) consecutive ports that no other test of this run is given while
    this one can still be using them: the next base of this worker's block whose SPAN ports
    are all free now."""
    assert 1 <= n <= SPAN, n
    for _ in range(2000):
        base = next(_BASES)
        if all(_free(p) for p in range(base, base + SPAN)):
            return list(range(base, base + n))
    raise RuntimeError("no free span of ports left in this worker's block")


def free_port_pair() -> int:
    """A base port P with P and P+1 free now, P+SPAN-1 the last this test may take (each test
    gets its own)."""
    return own_ports(2)[0]


def read_messages(path: Path) -> dict[str, list]:
    """topic -> list of (log_time, data bytes), in file order."""
    out: dict[str, list] = {}
    with open(path, "rb") as fh:
        for _schema, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((msg.log_time, msg.data))
    return out


def fin_commands(path: Path) -> list[tuple[int, float]]:
    """(t_ns, fin command) of every control step in a log, from arc/fsw/control."""
    rows = [json.loads(d) for _, d in read_messages(path)["arc/fsw/control"]]
    return [(r["t_ns"], r["output_rad"]) for r in sorted(rows, key=lambda r: r["seq"])]


def scenario_copy(tmp_path: Path, edit=lambda text: text, builtin: str = "vanguard",
                  name: str = "edited.toml") -> Path:
    """A built-in scenario written to tmp_path after ``edit``, its data files still found
    (their names made absolute)."""
    import re

    from bridge.wire.scenario import BUILTIN_DIR

    text = (BUILTIN_DIR / f"{builtin}.toml").read_text()
    text = re.sub(r'"([\w.-]+\.(?:eng|csv))"',
                  lambda m: f'"{(BUILTIN_DIR / m.group(1)).as_posix()}"', text)
    path = tmp_path / name
    path.write_text(edit(text))
    return path


def start_flight(port: int, out: Path, *extra: str):
    """``arc-sitl run`` in real time, in the background, for tests that break it mid-flight."""
    import subprocess
    import sys

    return subprocess.Popen(
        [sys.executable, "-m", "bridge.tools.cli", "run", "--mode", "realtime", "--max-time", "30",
         "--port", str(port), "--out", str(out), "--no-plot", *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)



def recv_within(inbox, timeout_s: float = 60.0, what: str = "a message"):
    """The next message of a Zenoh inbox, or a test failure after ``timeout_s``. zenoh's own
    ``recv()`` has no timeout: a lost message would hang the suite instead of failing it.
    The limit is only against that; nothing is judged by how long the message took."""
    import time

    deadline = time.monotonic() + timeout_s
    while (msg := inbox.try_recv()) is None:
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {timeout_s:g} s")
        time.sleep(0.001)
    return msg
