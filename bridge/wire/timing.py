"""Durations a loop measures of itself, in fixed memory: a flight of any length keeps the
same few hundred counters, so a 10-minute 1 kHz loop costs no more than a 2-second one.

Samples go into logarithmic bins (``BINS_PER_DECADE`` per decade from 100 ns to 100 s): a
quantile is the geometric centre of its bin, within 1.2 % of the true value; the mean and the
maximum are exact.
"""

from __future__ import annotations

import math

LOW_S = 1e-7
DECADES = 9
BINS_PER_DECADE = 100
_SCALE = BINS_PER_DECADE / math.log(10.0)
_NBINS = DECADES * BINS_PER_DECADE


class Durations:
    __slots__ = ("counts", "n", "total", "max")

    def __init__(self) -> None:
        self.counts = [0] * (_NBINS + 2)  # [0]: below LOW_S, [-1]: above the top
        self.n = 0
        self.total = 0.0
        self.max = 0.0

    def add(self, seconds: float) -> None:
        self.n += 1
        self.total += seconds
        if seconds > self.max:
            self.max = seconds
        if seconds < LOW_S:
            self.counts[0] += 1
        else:
            self.counts[min(int(math.log(seconds / LOW_S) * _SCALE) + 1, _NBINS + 1)] += 1

    def quantile(self, q: float) -> float:
        """The ``q`` quantile [s] (0 <= q <= 1); nan when nothing was added."""
        if self.n == 0:
            return math.nan
        rank = q * (self.n - 1)
        seen = 0
        for i, k in enumerate(self.counts):
            seen += k
            if seen > rank:
                if i == 0:
                    return LOW_S
                if i == _NBINS + 1:
                    return self.max
                return min(LOW_S * math.exp((i - 0.5) / _SCALE), self.max)
        return self.max

    def summary(self, prefix: str) -> dict[str, float]:
        """``{prefix}_median_s``, ``_p99_s``, ``_max_s``, ``_mean_s``; empty when nothing came."""
        if self.n == 0:
            return {}
        return {f"{prefix}_median_s": self.quantile(0.5), f"{prefix}_p99_s": self.quantile(0.99),
                f"{prefix}_max_s": self.max, f"{prefix}_mean_s": self.total / self.n}
