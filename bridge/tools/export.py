"""``arc-sitl export LOG.mcap --mat out.mat --csv DIR``: a log for MATLAB or a spreadsheet.

The ``.mat`` file holds one struct per contract channel in the layout the thesis's loop saved
(a MATLAB timeseries: a time vector plus a data matrix): ``<name>.Time`` (N x 1, seconds of
simulated time), ``<name>.Data`` (N x M) and ``<name>.Names`` (the M column names, vectors
split into ``_x``, ``_y``, ``_z``). Written with ``scipy.io.savemat``. Non-finite values are
NaN; text fields are left out. ``--csv`` writes the same columns, one file per channel.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from bridge import logs
from bridge.wire import contract as c

CHANNEL_NAMES = {
    c.KEY_IMU: "imu",
    c.KEY_TRUTH: "truth",
    c.KEY_FSW_CONTROL: "control",
    c.KEY_FAULT: "fault",
    c.KEY_TICK: "tick",
}


def _columns(rows: list[dict]) -> list[str]:
    cols = []
    for k, v in rows[0].items():
        if isinstance(v, list):
            cols += [f"{k}_{axis}" for axis in "xyz"[:len(v)]]
        elif isinstance(v, bool | int | float) or v is None:
            cols.append(k)
    return cols


def _row(d: dict) -> list[float]:
    out = []
    for v in d.values():
        if isinstance(v, list):
            out += [math.nan if x is None else float(x) for x in v]
        elif isinstance(v, bool | int | float) or v is None:
            out.append(math.nan if v is None else float(v))
    return out


def tables(path: Path) -> dict[str, tuple[list[str], np.ndarray, np.ndarray]]:
    """name -> (column names, time vector [s], data matrix), for each contract channel."""
    log = logs.read(path)
    out = {}
    for topic, name in CHANNEL_NAMES.items():
        msgs = log.by_topic(topic)
        if not msgs:
            continue
        rows = [json.loads(d) for _, _, d in msgs]
        t = np.array([ti * 1e-9 for _, ti, _ in msgs])
        order = np.argsort(t, kind="stable")
        data = np.array([_row(r) for r in rows], dtype=float)[order]
        out[name] = (_columns(rows), t[order], data)
    return out


def export_mat(path: Path, mat: Path) -> list[str]:
    from scipy.io import savemat

    structs = {}
    for name, (cols, t, data) in tables(path).items():
        structs[name] = {"Time": t.reshape(-1, 1), "Data": data,
                         "Names": np.array(cols, dtype=object)}
    savemat(mat, structs, do_compression=True)
    return sorted(structs)


def export_csv(path: Path, folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, (cols, t, data) in tables(path).items():
        f = folder / f"{name}.csv"
        with f.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", *cols])
            for ti, row in zip(t, data, strict=True):
                w.writerow([repr(float(ti)), *(repr(float(x)) for x in row)])
        written.append(f)
    return written
