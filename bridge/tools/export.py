"""``arc-sitl export LOG.mcap --mat out.mat --csv DIR``: a log for MATLAB or a spreadsheet.

The ``.mat`` file holds one struct per contract channel in the layout the thesis's loop saved
(a MATLAB timeseries: a time vector plus a data matrix): ``<name>.Time`` (N x 1, seconds of
simulated time), ``<name>.Data`` (N x M) and ``<name>.Names`` (the M column names, vectors
split into ``_x``, ``_y``, ``_z``). Written with ``scipy.io.savemat``. Non-finite values are
NaN; text fields are left out. ``--csv`` writes the same columns, one file per channel.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from bridge import logs
from bridge.wire import contract as c

COMMON_CHANNELS = {
    c.KEY_TRUTH: "truth",
    c.KEY_FSW_CONTROL: "control",
    c.KEY_FAULT: "fault",
    c.KEY_TICK: "tick",
}


def _columns(msg) -> list[str]:
    cols = []
    for k, v in msg.to_dict().items():
        if isinstance(v, list | tuple):
            cols += [f"{k}_{axis}" for axis in ("xyz" if len(v) <= 3 else range(len(v)))][
                :len(v)]
        elif isinstance(v, bool | int | float):
            cols.append(k)
    return [str(x) for x in cols]


def _row(msg) -> list[float]:
    out = []
    for v in msg.to_dict().values():
        if isinstance(v, list | tuple):
            out += [float(x) for x in v]
        elif isinstance(v, bool | int | float):
            out.append(float(v))
    return out


def tables(path: Path) -> dict[str, tuple[list[str], np.ndarray, np.ndarray]]:
    """name -> (column names, time vector [s], data matrix), for each contract channel: the
    vehicle's samples (named as its sample key, ``imu`` for the rocket), ``truth``,
    ``control``, ``fault``, ``tick``. Messages are decoded with the flight's own types."""
    log = logs.read(path)
    topics = c.topics(logs.flight_scenario(log), log.metadata.get("run", {}).get("controller"))
    names = {topics.sample_key: topics.vehicle.sample_name, **COMMON_CHANNELS}
    out = {}
    for topic, name in names.items():
        msgs = log.by_topic(topic)
        if not msgs:
            continue
        cls = topics.json[topic]
        rows = [logs.decoded_one(log, topic, cls, d) for _, _, d in msgs]
        t = np.array([ti * 1e-9 for _, ti, _ in msgs])
        order = np.argsort(t, kind="stable")
        data = np.array([_row(r) for r in rows], dtype=float)[order]
        out[name] = (_columns(rows[0]), t[order], data)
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
