"""Fixtures shared by the tests; the helpers themselves are in ``sitl_helpers``."""

from __future__ import annotations

import os
import sys
import tempfile

import pytest

# Under mutation testing (mutmut sets MUTANT_UNDER_TEST) the rocket's kernel runs as plain
# Python: numba cannot compile the functions mutmut puts in front of each mutated one. This
# must be said before numba is first imported.
if "MUTANT_UNDER_TEST" in os.environ:
    os.environ["NUMBA_DISABLE_JIT"] = "1"


def _bytecode_outside_the_tree() -> None:
    """Where ``PYTHONDONTWRITEBYTECODE`` is set, every one of the suite's hundreds of child
    processes would compile the project's modules again (a quarter of a second each here).
    Keep the wish, no bytecode in the source tree, and cache it in a folder of this user's
    under the temporary directory instead, for this process and every child it starts."""
    if not os.environ.get("PYTHONDONTWRITEBYTECODE") or os.environ.get("PYTHONPYCACHEPREFIX"):
        return
    folder = os.path.join(tempfile.gettempdir(), f"arc-sitl-pycache-{os.getuid()}")
    try:
        os.makedirs(folder, mode=0o700, exist_ok=True)
        if os.stat(folder).st_uid != os.getuid():  # someone else's: not ours to trust
            return
    except OSError:
        return
    del os.environ["PYTHONDONTWRITEBYTECODE"]
    os.environ["PYTHONPYCACHEPREFIX"] = folder
    sys.dont_write_bytecode = False
    sys.pycache_prefix = folder


_bytecode_outside_the_tree()

from sitl_helpers import free_port_pair  # noqa: E402


@pytest.fixture
def port() -> int:
    """A base port P with P and P+1 free, so no two tests share a Zenoh endpoint."""
    return free_port_pair()


@pytest.fixture(scope="session")
def fixed_points(tmp_path_factory, worker_id):
    """``arc-sitl identify --fixed-points --json``, run once: (its output, the file it is in).
    The six runs take several seconds; the identification and the schedule tests share them,
    also from two workers of one run (``-n``): the first to come makes them, under a lock in
    the run's own temporary folder, and the other reads what it made."""
    import fcntl
    import json

    from sitl_helpers import arc_sitl

    if worker_id == "master":  # one process: nobody to share with
        out = tmp_path_factory.mktemp("fixed-points")
    else:  # the folder every worker of this run has in common (not of an earlier run)
        out = tmp_path_factory.getbasetemp().parent / "fixed-points"
        out.mkdir(exist_ok=True)
    path = out / "points.json"
    with open(out.parent / "fixed-points.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.exists():
            r = arc_sitl("identify", "--fixed-points", "--out-dir", str(out), "--json")
            assert r.returncode == 0, r.stderr
            tmp = path.with_suffix(".part")
            tmp.write_text(r.stdout)
            tmp.rename(path)
    return json.loads(path.read_text()), path
