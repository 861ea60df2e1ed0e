"""Timing figures a loop takes of itself, in constant memory: a flight of any length keeps one
HdrHistogram per figure (about 100 kB) instead of every value, at three significant digits
(0.1 %), with the maximum and the mean exact. The real-time loops' period errors and cycle
times, and each process's share of a lockstep step, are kept this way. ``CpuMeter`` is what a
process's flight loop cost the machine: the CPU time of all its threads (Zenoh's included) and
how often they were switched out."""

from __future__ import annotations

import resource

from hdrh.histogram import HdrHistogram

NS = 1_000_000_000
HIGHEST_NS = 3600 * NS  # an hour late is still recorded; beyond, the maximum is kept alone


class Spread:
    """The distribution of a non-negative duration [s]: ``add`` per value, then ``median``,
    ``p99`` and ``max``."""

    def __init__(self) -> None:
        self._h = HdrHistogram(1, HIGHEST_NS, 3)
        self.count = 0
        self.total = 0.0
        self.max = 0.0

    def add(self, seconds: float) -> None:
        self._h.record_value(min(max(int(seconds * NS), 0), HIGHEST_NS))
        self.count += 1
        self.total += seconds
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

    @property
    def mean(self) -> float:
        return self.total / self.count if self.count else float("nan")

    def summary(self, prefix: str) -> dict[str, float]:
        """``{prefix}_median_s``, ``_p99_s``, ``_max_s``, ``_mean_s``; empty when nothing came."""
        if not self.count:
            return {}
        return {f"{prefix}_median_s": self.median, f"{prefix}_p99_s": self.p99,
                f"{prefix}_max_s": self.max, f"{prefix}_mean_s": self.mean}


class CpuMeter:
    """The CPU time (user and system) of every thread of this process since the meter was made,
    and its threads' context switches: voluntary (a thread waited: a blocking ``recv``, a
    sleep) and involuntary (one was preempted). From ``getrusage``."""

    def __init__(self) -> None:
        self._start = resource.getrusage(resource.RUSAGE_SELF)

    def summary(self, prefix: str) -> dict[str, float]:
        """``{prefix}_cpu_s``, ``{prefix}_waits`` and ``{prefix}_preempted`` so far."""
        a, b = self._start, resource.getrusage(resource.RUSAGE_SELF)
        return {f"{prefix}_cpu_s": (b.ru_utime - a.ru_utime) + (b.ru_stime - a.ru_stime),
                f"{prefix}_waits": float(b.ru_nvcsw - a.ru_nvcsw),
                f"{prefix}_preempted": float(b.ru_nivcsw - a.ru_nivcsw)}
