"""Progress bars on long work (docs/running.md, "Progress on long work"): every command that
flies many runs, run as a user runs it, in its own process. With stdout and stderr as pipes (a
script, CI, a log) nothing of the bar appears; with stderr on a real pseudo-terminal (a person
watching) the bar appears with the command's own total and ends at total/total, and stdout,
a pipe still, holds the result alone; ``--json`` turns the bar off even on the terminal."""

from __future__ import annotations

import fcntl
import os
import re
import select
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest

from bridge.tools import progress
from bridge.tools.fixed_runs import TABLE_4_1
from bridge.wire import scenario as scn

from sitl_helpers import ROOT, arc_sitl, scenario_copy

METER = re.compile(r"(\d+)/(\d+) \[")  # tqdm's "n/total [elapsed<remaining, rate]"


def _fast_roll(text: str) -> str:
    """A Vanguard whose roll damping is a hundred times the thesis's: the six fixed-condition
    runs last 5 time constants of about 1 s to 11 s instead of 100 s to 1,150 s."""
    assert "cd0_per_rad = 0.01" in text
    return text.replace("cd0_per_rad = 0.01", "cd0_per_rad = 1.0")


CAMPAIGN = """\
scenario = "ksp"
controllers = ["pi-ksp"]
flights = 3
seed = 5

[overrides]
"timing.max_time_s" = 1.0

[dispersions]
"sensors.gyro.bias" = { normal = [0.05, 0.02] }

[criteria]
saturated_fraction = "< 0.5"
"""


def command(name: str, inputs: Path, out: Path) -> tuple[list[str], int, str]:
    """(arguments, the bar's total, its label) of one command, in a small, quick
    configuration, its output under ``out``."""
    fast = str(inputs / "fast-roll.toml")
    return {
        "compare": (["compare", "--scenario", "ksp", "--set", "timing.max_time_s=2",
                     "--out", str(out / "compare")], len(scn.load("ksp").study), "compare"),
        "identify": (["identify", "--fixed-points", "--scenario", fast,
                      "--out-dir", str(out / "points")], len(TABLE_4_1), "fixed points"),
        "schedule": (["design", "schedule", "--scenario", fast, "--overshoot", "7",
                      "--settling", "1.2"], len(TABLE_4_1), "fixed points"),
        "design": (["design", "pi", "--gain", "2.4", "--tau", "2.25", "--overshoot", "10",
                    "--settling", "4", "--fly", "--scenario", "ksp", "--in-process",
                    "--no-plot", "--out", str(out / "design")], 1, "design"),
        "bench": (["bench", "--runs", "1", "--quick"], 2, "bench"),  # a run: two configurations
        "campaign": (["campaign", str(inputs / "quick.toml"), "--workers", "1",
                      "--out", str(out / "campaign")], 3, "campaign"),
    }[name]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("progress-inputs")
    scenario_copy(folder, _fast_roll, name="fast-roll.toml")
    (folder / "quick.toml").write_text(CAMPAIGN)
    return folder


def on_terminal(*args: str, timeout: float = 300.0) -> tuple[int, str, str]:
    """Run ``arc-sitl`` with its stderr on a pseudo-terminal of 120 columns and its stdout on
    a pipe; (exit code, stdout, everything the terminal received), read until the last holder
    of the terminal's other end has closed it."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "bridge.tools.cli", *args], cwd=ROOT,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave)
    os.close(slave)
    out_fd = proc.stdout.fileno()
    received = {master: bytearray(), out_fd: bytearray()}
    open_fds = set(received)
    deadline = time.monotonic() + timeout
    try:
        while open_fds:
            left = deadline - time.monotonic()
            assert left > 0, f"arc-sitl {' '.join(args)} still running after {timeout:g} s"
            ready, _, _ = select.select(list(open_fds), [], [], left)
            for fd in ready:
                try:
                    data = os.read(fd, 65536)
                except OSError:  # EIO: the terminal's other end is closed everywhere
                    data = b""
                if data:
                    received[fd].extend(data)
                else:
                    open_fds.discard(fd)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
        proc.stdout.close()
    return code, received[out_fd].decode(), received[master].decode(errors="replace")


def assert_no_bar(text: str) -> None:
    assert not METER.search(text) and "\r" not in text, text


def assert_bar(shown: str, total: int, label: str) -> None:
    meters = [(int(n), int(t)) for n, t in METER.findall(shown)]
    assert meters, shown
    assert {t for _, t in meters} == {total}, shown  # one bar, the command's total
    assert meters[-1] == (total, total), shown  # ... and it finished
    assert f"{label}: 100%" in shown, shown


NAMES = ["compare", "identify", "schedule", "design", "bench", "campaign"]


# Every command decides by the same rule (``progress.shown``, tested on its own below); two
# commands of different kinds (flights in this process, flights on Dask workers) stand for
# the rest on pipes and under --json, which keeps the suite's time in bounds.
@pytest.mark.integration
@pytest.mark.parametrize("name", ["identify", "campaign"])
def test_pipes_get_no_bar(inputs, name, tmp_path):
    args, _, _ = command(name, inputs, tmp_path)
    proc = arc_sitl(*args)
    assert proc.returncode == 0, proc.stderr
    assert_no_bar(proc.stderr)
    assert_no_bar(proc.stdout)


@pytest.mark.integration
@pytest.mark.parametrize("name", [  # schedule and identify share the fixed points' bar
    pytest.param(n, marks=pytest.mark.slow) if n == "schedule" else n for n in NAMES])
def test_a_terminal_gets_the_bar_and_stdout_the_result_alone(inputs, name, tmp_path):
    args, total, label = command(name, inputs, tmp_path)
    code, out, shown = on_terminal(*args)
    assert code == 0, shown
    assert_bar(shown, total, label)
    assert_no_bar(out)
    assert out.strip(), "no result on stdout"


@pytest.mark.integration
@pytest.mark.parametrize("name", ["compare", "design"])
def test_json_turns_the_bar_off_on_a_terminal(inputs, name, tmp_path):
    import json

    args, _, _ = command(name, inputs, tmp_path)
    code, out, shown = on_terminal(*args, "--json")
    assert code == 0, shown
    assert_no_bar(shown)
    json.loads(out)


# --- the rule itself, on a real terminal and a real pipe -------------------------------------

def test_the_rule_is_a_terminal_and_no_json():
    master, slave = os.openpty()
    read_end, write_end = os.pipe()
    with open(slave, "w") as tty, open(write_end, "w") as pipe:
        assert progress.shown(False, tty)
        assert not progress.shown(True, tty)
        assert not progress.shown(False, pipe)
        assert not progress.shown(True, pipe)
    assert not progress.shown(False, tty)  # closed
    os.close(master)
    os.close(read_end)
