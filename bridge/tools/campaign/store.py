"""A campaign's results on disk, written as flights finish and combined at the end.

Each run of the campaign (the first, and each ``--resume``) appends to its own Arrow IPC
stream, ``parts/part-NNN.arrows``: one record batch per finished flight, handed to the
operating system at once, so a campaign killed at any moment keeps every flight it had
received. A batch cut short by the kill is the flight that was being written; reading
stops before it, and that flight is flown again. ``combine`` writes ``results.parquet`` and
``results.csv`` from all parts, one row per (flight, controller), in order.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

PARTS = "parts"


def schema(plan) -> pa.Schema:
    """The columns of a campaign's rows, known before any flight: every metric a float (a
    missing one null), every verdict a boolean."""
    c = plan.campaign
    types = {"flight": pa.int64(), "controller": pa.string(), "seed": pa.int64(),
             "end_reason": pa.string(), "passed": pa.bool_(), "error": pa.string()}
    for d in c.dispersions:
        types[d.path] = pa.int64() if d.kind == "integers" else pa.float64()
    for k in c.criteria:
        types[k.column] = pa.bool_()
    return pa.schema([(name, types.get(name, pa.float64())) for name in plan.columns()])


class ResultStore:
    """The rows a campaign has: those of earlier runs (``rows``), and this run's, appended
    by ``append``."""

    def __init__(self, out: Path, sch: pa.Schema):
        self.dir = out / PARTS
        self.dir.mkdir(parents=True, exist_ok=True)
        self.schema = sch
        self.earlier = read_parts(self.dir, sch)
        n = 1 + max((int(p.stem.split("-")[1]) for p in self.dir.glob("part-*.arrows")),
                    default=0)
        self.path = self.dir / f"part-{n:03d}.arrows"
        self._file = pa.OSFile(str(self.path), "wb")  # unbuffered: each batch is written out
        self._writer = ipc.new_stream(self._file, sch)
        self.appended = 0

    def done(self, controllers) -> set[int]:
        """Flights that have a row for every controller."""
        seen: dict[int, set] = {}
        t = self.earlier
        for f, k in zip(t.column("flight").to_pylist(), t.column("controller").to_pylist(),
                        strict=True):
            seen.setdefault(f, set()).add(k)
        want = set(controllers)
        return {f for f, ks in seen.items() if want <= ks}

    def append(self, rows: list[dict]) -> None:
        self._writer.write_batch(pa.RecordBatch.from_pylist(rows, schema=self.schema))
        self.appended += len(rows)

    def close(self) -> None:
        if not self._file.closed:
            self._writer.close()
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_parts(folder: Path, sch: pa.Schema) -> pa.Table:
    """Every complete batch of every part, in order of writing."""
    batches = []
    for p in sorted(folder.glob("part-*.arrows")):
        try:
            reader = ipc.open_stream(pa.OSFile(str(p)))
        except (pa.ArrowInvalid, OSError):  # killed before its first batch
            continue
        if not reader.schema.equals(sch):
            raise ValueError(f"{p}: its columns are not this campaign's")
        try:
            for batch in reader:
                batches.append(batch)
        except (pa.ArrowInvalid, OSError):  # the batch being written when it was killed
            pass
    return pa.Table.from_batches(batches, schema=sch)


def combine(out: Path, sch: pa.Schema, flights: int, controllers) -> pa.Table:
    """``results.parquet`` and ``results.csv``: one row per (flight, controller) for the
    campaign's first ``flights`` flights, the first recorded where there are two, in order
    of flight and then of the campaign's controllers."""
    t = read_parts(out / PARTS, sch)
    order = {k: j for j, k in enumerate(controllers)}
    first: dict[tuple[int, int], int] = {}
    for idx, (f, k) in enumerate(zip(t.column("flight").to_pylist(),
                                     t.column("controller").to_pylist(), strict=True)):
        if f < flights and k in order:
            first.setdefault((f, order[k]), idx)
    t = t.take(pa.array([first[key] for key in sorted(first)], type=pa.int64()))
    pq.write_table(t, out / "results.parquet")
    pacsv.write_csv(t, out / "results.csv")
    return t
