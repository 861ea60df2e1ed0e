"""Timing figures of a real-time loop in constant memory: a flight of any length keeps one
HdrHistogram per figure (about 100 kB) instead of every value, at three significant digits
(0.1 %), with the maximum exact."""

from __future__ import annotations

from hdrh.histogram import HdrHistogram

NS = 1_000_000_000
HIGHEST_NS = 3600 * NS  # an hour late is still recorded; beyond, the maximum is kept alone


class Spread:
    """The distribution of a non-negative duration [s]: ``add`` per value, then ``median``,
    ``p99`` and ``max``."""

    def __init__(self) -> None:
        self._h = HdrHistogram(1, HIGHEST_NS, 3)
        self.count = 0
        self.max = 0.0

    def add(self, seconds: float) -> None:
        self._h.record_value(min(max(int(seconds * NS), 0), HIGHEST_NS))
        self.count += 1
        if seconds > self.max:
            self.max = seconds

    def quantile(self, q: float) -> float:
        return min(self._h.get_value_at_percentile(100.0 * q) / NS, self.max)

    @property
    def median(self) -> float:
        return self.quantile(0.5)

    @property
    def p99(self) -> float:
        return self.quantile(0.99)
