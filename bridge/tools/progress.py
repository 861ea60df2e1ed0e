"""The progress bar of the commands that fly many runs, and the one rule of when it shows.

``arc-sitl compare``, ``identify --fixed-points``, ``design pi --fly``, ``design schedule``
(when it flies the points), ``bench`` and ``campaign`` can take minutes. Each shows tqdm's bar
(runs done of the total, elapsed, time left, rate) to a person watching, and nothing to a
script:

- the bar is drawn on stderr, so stdout stays the result a script reads (the table, or the
  JSON), whatever the bar does;
- it shows only when stderr is a terminal: redirected to a file or a pipe (CI, a log, a
  test's ``capture_output``), stderr gets no bar at all, not even a last line, and holds only
  the command's messages;
- ``--json`` turns it off even on a terminal: that output is for a program.

The commands' library functions take a ``progress`` flag, off by default, so that a caller in
Python (a test, another tool) gets no bar it did not ask for; the command line sets it from
``shown``.
"""

from __future__ import annotations

import sys
from typing import TextIO

from tqdm import tqdm


def shown(json_output: bool = False, stream: TextIO | None = None) -> bool:
    """Whether a command draws its bar: not ``--json``, and ``stream`` (stderr, where the bar
    goes) a terminal."""
    stream = sys.stderr if stream is None else stream
    if json_output or stream is None:
        return False
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # a stand-in without isatty, or a closed stream
        return False


def bar(total: int, desc: str, unit: str, show: bool, **kwargs) -> tqdm:
    """A bar of ``total`` runs on stderr, drawn only if ``show`` (from ``shown``). Use it as a
    context manager and ``update()`` once per run done; closed, it leaves its last line on
    the terminal (total/total once every run is done)."""
    return tqdm(total=total, desc=desc, unit=unit, disable=not show, file=sys.stderr,
                dynamic_ncols=True, mininterval=0.5, **kwargs)
