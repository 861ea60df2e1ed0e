"""Unit tests of ``bridge.wire.timing.Durations``, the fixed-memory record of a loop's own
durations behind the lockstep split and the bench."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.wire.timing import Durations


def test_quantiles_are_within_the_bin_width_of_the_exact_ones():
    rng = np.random.default_rng(3)
    xs = rng.lognormal(mean=math.log(300e-6), sigma=0.8, size=20_000)
    d = Durations()
    for x in xs:
        d.add(float(x))
    for q in (0.01, 0.5, 0.9, 0.99):
        exact = float(np.quantile(xs, q, method="lower"))
        assert d.quantile(q) == pytest.approx(exact, rel=0.012), q
    assert d.max == float(xs.max())
    assert d.total / d.n == pytest.approx(float(xs.mean()), rel=1e-12)
    s = d.summary("work")
    assert set(s) == {"work_median_s", "work_p99_s", "work_max_s", "work_mean_s"}
    assert s["work_median_s"] <= s["work_p99_s"] <= s["work_max_s"]


def test_memory_does_not_grow_with_the_number_of_durations():
    d = Durations()
    bins = len(d.counts)
    for k in range(100_000):
        d.add(1e-6 * (1 + k % 977))
    assert len(d.counts) == bins and d.n == 100_000


def test_out_of_range_durations_are_kept_and_an_empty_record_says_so():
    d = Durations()
    assert math.isnan(d.quantile(0.5)) and d.summary("x") == {}
    d.add(0.0)
    d.add(1e-9)
    d.add(1e4)  # beyond the top bin: its quantile is the exact maximum
    assert d.quantile(0.0) == pytest.approx(1e-7)
    assert d.quantile(1.0) == 1e4 and d.max == 1e4 and d.n == 3
