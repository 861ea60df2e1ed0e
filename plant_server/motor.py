"""Solid-motor thrust from a RASP ``.eng`` thrust-curve file (the format of thrustcurve.org,
OpenRocket and RocketPy).

A RASP file is comment lines starting with ``;``, one header line of seven fields
``name diameter_mm length_mm delays propellant_kg total_kg manufacturer``, then
``time_s thrust_n`` pairs in increasing time, the last at zero thrust (burnout). An implicit
first point at (0, 0) is assumed and is not written; many published files write it anyway,
and this reader takes both forms as the same curve (RocketPy's does not: it adds the point
again and reads a NaN impulse, so the files shipped here leave it out). Thrust is linear
between points and zero outside them.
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
    times_s: tuple[float, ...]  # from 0.0, the implicit first point included
    thrusts_n: tuple[float, ...]
    origin_written: bool = False  # the file wrote the implicit (0, 0) point

    @property
    def burn_time_s(self) -> float:
        """The last point's time, as RASP defines it (not NFPA 1125's 5 % of peak)."""
        return self.times_s[-1]

    @property
    def peak_thrust_n(self) -> float:
        return max(self.thrusts_n)

    def total_impulse_ns(self) -> float:
        """Trapezoidal integral of the curve [N s]; exact for the linear interpolation used."""
        t, f = self.times_s, self.thrusts_n
        return sum((t[i + 1] - t[i]) * (f[i + 1] + f[i]) / 2 for i in range(len(t) - 1))

    def average_thrust_n(self) -> float:
        return self.total_impulse_ns() / self.burn_time_s

    def thrust(self, t_s: float) -> float:
        t = self.times_s
        if t_s <= 0.0 or t_s >= t[-1]:
            return 0.0
        i = bisect.bisect_right(t, t_s) - 1
        t0, t1 = t[i], t[i + 1]
        f0, f1 = self.thrusts_n[i], self.thrusts_n[i + 1]
        return f0 + (f1 - f0) * (t_s - t0) / (t1 - t0)


def impulse_class(total_ns: float) -> str:
    """The NAR/ISO motor class of a total impulse: A up to 2.5 N s, each letter doubling
    (B up to 5, C up to 10, ...), 1/2A, 1/4A, 1/8A below."""
    if not total_ns > 0:
        raise ValueError(f"a motor class needs a positive total impulse, got {total_ns}")
    for name, top in (("1/8A", 0.3125), ("1/4A", 0.625), ("1/2A", 1.25)):
        if total_ns <= top:
            return name
    n = 0
    while total_ns > 2.5 * 2.0**n:
        n += 1
    if n > 25:
        raise ValueError(f"{total_ns:.6g} N s is beyond class Z")
    return chr(ord("A") + n)


def read_eng(path: Path | str) -> ThrustCurve:
    path = Path(path)
    header: list[str] | None = None
    points: list[tuple[float, float]] = []
    last_line = 0
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split(";", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if header is None:
            if len(parts) < 7:
                raise EngFileError(f"{path.name}:{lineno}: header needs 7 fields (name "
                                   f"diameter length delays propellant total manufacturer), "
                                   f"got {parts}")
            try:
                nums = [float(x) for x in parts[1:3]] + [float(x) for x in parts[4:6]]
            except ValueError:
                raise EngFileError(f"{path.name}:{lineno}: header fields 2, 3, 5, 6 must be "
                                   f"numbers, got {parts}") from None
            if not all(math.isfinite(x) and x >= 0 for x in nums) or nums[2] > nums[3]:
                raise EngFileError(f"{path.name}:{lineno}: header sizes and masses must be "
                                   f"non-negative, the propellant (field 5) no more than the "
                                   f"loaded total (field 6), got {parts}")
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
        if t < 0:
            raise EngFileError(f"{path.name}:{lineno}: negative time {t}")
        if points and t <= points[-1][0]:
            raise EngFileError(f"{path.name}:{lineno}: times must increase, {t} after "
                               f"{points[-1][0]}")
        if f < 0:
            raise EngFileError(f"{path.name}:{lineno}: negative thrust {f}")
        points.append((t, f))
        last_line = lineno
    if header is None or not points:
        raise EngFileError(f"{path.name}: no thrust curve")
    if points[-1][1] != 0.0:
        raise EngFileError(f"{path.name}:{last_line}: the last point must have zero thrust "
                           f"(it marks burnout), got {points[-1][1]}")
    origin_written = points[0] == (0.0, 0.0)
    if points[0][0] > 0.0:  # the implicit first point
        points.insert(0, (0.0, 0.0))
    if max(f for _, f in points) == 0.0:
        raise EngFileError(f"{path.name}: the curve has no thrust")
    return ThrustCurve(
        name=header[0],
        diameter_mm=nums[0],
        length_mm=nums[1],
        propellant_kg=nums[2],
        total_kg=nums[3],
        manufacturer=" ".join(header[6:]),
        times_s=tuple(p[0] for p in points),
        thrusts_n=tuple(p[1] for p in points),
        origin_written=origin_written,
    )
