"""Solid-motor thrust from a RASP ``.eng`` thrust-curve file (the format of thrustcurve.org,
OpenRocket and RocketPy).

A RASP file is comment lines starting with ``;``, one header line
``name diameter_mm length_mm delays propellant_kg total_kg manufacturer``, then
``time_s thrust_n`` pairs. Thrust is linear between points and zero outside them; a curve
that does not start at t = 0 is taken to ramp from zero at t = 0.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from pathlib import Path


class EngFileError(ValueError):
    pass


@dataclass(frozen=True)
class ThrustCurve:
    name: str
    diameter_mm: float
    length_mm: float
    propellant_kg: float
    total_kg: float
    manufacturer: str
    times_s: tuple[float, ...]
    thrusts_n: tuple[float, ...]

    @property
    def burn_time_s(self) -> float:
        return self.times_s[-1]

    def total_impulse_ns(self) -> float:
        """Trapezoidal integral of the curve [N s]; exact for the linear interpolation used."""
        t, f = self.times_s, self.thrusts_n
        return sum((t[i + 1] - t[i]) * (f[i + 1] + f[i]) / 2 for i in range(len(t) - 1))

    def thrust(self, t_s: float) -> float:
        t = self.times_s
        if t_s <= 0.0 or t_s >= t[-1]:
            return 0.0
        i = bisect.bisect_right(t, t_s) - 1
        t0, t1 = t[i], t[i + 1]
        f0, f1 = self.thrusts_n[i], self.thrusts_n[i + 1]
        return f0 + (f1 - f0) * (t_s - t0) / (t1 - t0)


def read_eng(path: Path) -> ThrustCurve:
    header: list[str] | None = None
    points: list[tuple[float, float]] = []
    for lineno, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.split(";", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if header is None:
            if len(parts) < 7:
                raise EngFileError(f"{path.name}:{lineno}: header needs 7 fields, got {parts}")
            try:
                nums = [float(x) for x in parts[1:3]] + [float(x) for x in parts[4:6]]
            except ValueError:
                raise EngFileError(f"{path.name}:{lineno}: header fields 2, 3, 5, 6 must be "
                                   f"numbers, got {parts}") from None
            header = parts
            continue
        if len(parts) != 2:
            raise EngFileError(f"{path.name}:{lineno}: expected 'time thrust', got {line!r}")
        try:
            t, f = float(parts[0]), float(parts[1])
        except ValueError:
            raise EngFileError(f"{path.name}:{lineno}: not numbers: {line!r}") from None
        if not (math.isfinite(t) and math.isfinite(f)):
            raise EngFileError(f"{path.name}:{lineno}: not finite: {line!r}")
        if points and t <= points[-1][0]:
            raise EngFileError(f"{path.name}:{lineno}: times must increase")
        if f < 0:
            raise EngFileError(f"{path.name}:{lineno}: negative thrust")
        points.append((t, f))
    if header is None or len(points) < 2:
        raise EngFileError(f"{path.name}: no thrust curve")
    if points[0][0] > 0.0:
        points.insert(0, (0.0, 0.0))
    return ThrustCurve(
        name=header[0],
        diameter_mm=nums[0],
        length_mm=nums[1],
        propellant_kg=nums[2],
        total_kg=nums[3],
        manufacturer=" ".join(header[6:]),
        times_s=tuple(p[0] for p in points),
        thrusts_n=tuple(p[1] for p in points),
    )
