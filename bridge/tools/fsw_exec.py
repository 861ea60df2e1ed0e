"""``arc-sitl run --hil LINE --fsw-exec COMMAND``: the flight computer of a HIL line started by
the run, so one command flies the whole loop.

The launcher starts it once the bridge says its line is open (``line_open``: a ``tcp:`` client
then finds it listening, a ``udpout:`` one a port to send to), with ``{url}``, ``{host}`` and
``{port}`` in the command replaced by its own end of a socket line (``command``); its output
goes to ``fsw-exec.log``; it runs in a process group of its own, which ``stop`` ends after the
flight if it has not ended on its own.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import time
from pathlib import Path

from bridge.tools.launcher import LaunchError, _last_line
from bridge.wire import contract as c
from bridge.wire.hil_protocol import LINE_OPEN_TEXT, parse_link

FSW_EXEC_GRACE_S = 2.0  # after the flight: to exit on its own, then after SIGTERM
LINE_OPEN_TIMEOUT_S = 30.0  # how long the bridge may take to open its HIL line


def command(text: str, hil: str, bridge_url: str | None = None) -> list[str]:
    """``--fsw-exec``'s words, with ``{url}``, ``{host}`` and ``{port}`` the other end of the
    line the bridge opened (``bridge_url``; before it is open, of ``hil``). A command that
    does not split, is empty, or has a placeholder on a serial line is a ``LaunchError``."""
    try:
        words = shlex.split(text)
    except ValueError as exc:
        raise LaunchError(f"--fsw-exec {text!r}: {exc}") from None
    if not words:
        raise LaunchError("--fsw-exec: the command is empty")
    spec = parse_link(bridge_url or hil)
    marks = ("{url}", "{host}", "{port}")
    if not spec.is_socket:
        if any(m in w for w in words for m in marks):
            raise LaunchError("--fsw-exec: {url}, {host} and {port} name the other end of a "
                              f"socket line; the other end of the serial line {hil} is the "
                              "cable's")
        return words
    peer = spec.peer()
    values = {"{url}": peer.url, "{host}": peer.host, "{port}": str(peer.port)}
    out = []
    for w in words:
        for mark, value in values.items():
            w = w.replace(mark, value)
        out.append(w)
    return out


def line_open(log: Path, bridge: subprocess.Popen,
              timeout_s: float = LINE_OPEN_TIMEOUT_S) -> str:
    """The URL the bridge's HIL line opened on, from its log, as soon as it says so."""
    mark = f"arc-bridge: {LINE_OPEN_TEXT} "
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            text = log.read_text(errors="replace")
        except OSError:
            text = ""
        for line in text.splitlines():
            if line.startswith(mark):
                return line[len(mark):].strip()
        code = bridge.poll()
        if code is not None:
            raise LaunchError(f"{c.NODE_BRIDGE} exited with code {code}: "
                              f"{_last_line(log) or 'no output'}")
        if time.monotonic() > deadline:
            raise LaunchError(f"{c.NODE_BRIDGE} did not open its HIL line within "
                              f"{timeout_s:g} s")
        time.sleep(0.02)


def start(words: list[str], log: Path, env: dict) -> subprocess.Popen:
    """The flight computer's process, in a session of its own so that it and whatever it
    starts are stopped together."""
    try:
        with open(log, "wb") as fh:
            return subprocess.Popen(words, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
    except OSError as exc:
        raise LaunchError(f"--fsw-exec: cannot start {words[0]}: "
                          f"{exc.strerror or exc}") from None


def stop(proc: subprocess.Popen) -> bool:
    """Give the flight computer the grace to end on its own (it was told the flight is
    over), then SIGTERM (and SIGCONT, should it be stopped), then SIGKILL, to its process
    group; True when it had to be stopped. What it started and left behind is stopped too
    (the group outlives its leader while it has members, so its id is not reused)."""
    try:
        proc.wait(timeout=FSW_EXEC_GRACE_S)
        _signal_group(proc, signal.SIGTERM)
        return False
    except subprocess.TimeoutExpired:
        pass
    for sig in (signal.SIGTERM, signal.SIGCONT):
        _signal_group(proc, sig)
    try:
        proc.wait(timeout=FSW_EXEC_GRACE_S)
    except subprocess.TimeoutExpired:
        _signal_group(proc, signal.SIGKILL)
        proc.wait()
    return True


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass
