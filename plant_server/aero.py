"""Drag coefficient against Mach number from a two-column CSV table (``mach,cd``), the form
OpenRocket and RocketPy export and read. Linear between rows, held constant beyond the ends."""

from __future__ import annotations

import bisect
import csv
import math
from dataclasses import dataclass
from pathlib import Path


class DragTableError(ValueError):
    pass


@dataclass(frozen=True)
class DragTable:
    mach: tuple[float, ...]
    cd: tuple[float, ...]

    def __call__(self, mach: float) -> float:
        m = self.mach
        if mach <= m[0]:
            return self.cd[0]
        if mach >= m[-1]:
            return self.cd[-1]
        i = bisect.bisect_right(m, mach) - 1
        return self.cd[i] + (self.cd[i + 1] - self.cd[i]) * (mach - m[i]) / (m[i + 1] - m[i])


def read_drag_table(path: Path) -> DragTable:
    rows: list[tuple[float, float]] = []
    with Path(path).open(newline="") as fh:
        for lineno, row in enumerate(csv.reader(fh), 1):
            if not row or row[0].lstrip().startswith("#"):
                continue
            if lineno == 1 and row[0].strip().lower() == "mach":
                continue
            try:
                mach, cd = float(row[0]), float(row[1])
            except (ValueError, IndexError):
                msg = f"{path.name}:{lineno}: expected 'mach,cd', got {row}"
                raise DragTableError(msg) from None
            if not (math.isfinite(mach) and math.isfinite(cd)):
                raise DragTableError(f"{path.name}:{lineno}: not finite: {row}")
            if rows and mach <= rows[-1][0]:
                raise DragTableError(f"{path.name}:{lineno}: Mach numbers must increase")
            if cd < 0:
                raise DragTableError(f"{path.name}:{lineno}: negative drag coefficient")
            rows.append((mach, cd))
    if len(rows) < 2:
        raise DragTableError(f"{path.name}: needs at least two rows")
    return DragTable(tuple(r[0] for r in rows), tuple(r[1] for r in rows))
