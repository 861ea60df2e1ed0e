"""``bridge.tools.identify.fit`` on synthetic responses of known models, clean and noisy.

Stated tolerance (docs/thesis-study.md, "Identifying a plant from a log"): with white noise
of 5 % of the step's steady roll rate on every 100 Hz sample, the gain within 2 %, the time
constant within 5 %, a lag or dead time within 25 %; with the disturbance fitted as well (2 %
noise, 1 s before the step), the offset within 0.4 deg and the gain within 3 %. A clean fit is
within 1 % (the fit thins the samples to 800, which blurs the step's edge)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from bridge.tools.identify import fit

T = np.arange(0.0, 20.0, 0.01)
U = np.where(T >= 1.0, math.radians(10.0), 0.0)  # a 10 deg step at 1 s


def response(gain_per_rad, tau, lag=None, delay=None, offset_rad=0.0):
    den = [tau, 1.0] if lag is None else np.polymul([tau, 1.0], [lag, 1.0])
    u = U + offset_rad
    if delay is not None:
        u = np.interp(T - delay, T, u, left=u[0])
    _, y, _ = signal.lsim(([gain_per_rad], den), u, T)
    return y


def noisy(y, level, seed=7):
    return y + np.random.default_rng(seed).normal(0.0, level * np.max(np.abs(y)), y.shape)


def test_a_clean_first_order_step_is_recovered_exactly():
    m = fit(T, U, response(-13.75, 2.25), "first", unit_deg=10.0, offset=False)
    assert m.gain == pytest.approx(-13.75 * math.radians(10.0), rel=0.01)
    assert m.tau_s == pytest.approx(2.25, rel=0.01)
    assert m.fit_r2 > 0.99999


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_noisy_first_order_within_three_percent(seed):
    m = fit(T, U, noisy(response(-13.75, 2.25), 0.05, seed), "first", unit_deg=10.0,
            offset=False)
    assert m.gain == pytest.approx(-13.75 * math.radians(10.0), rel=0.02)
    assert m.tau_s == pytest.approx(2.25, rel=0.05)
    assert 0.9 < m.fit_r2 < 0.999  # the noise shows in the fit quality


@pytest.mark.parametrize("seed", [1, 4, 7])
def test_noisy_lag_within_tolerance(seed):
    m = fit(T, U, noisy(response(-13.75, 2.25, lag=0.4), 0.05, seed), "lag", unit_deg=10.0,
            offset=False)
    assert m.gain == pytest.approx(-13.75 * math.radians(10.0), rel=0.02)
    assert m.tau_s == pytest.approx(2.25, rel=0.05)
    assert m.lag_s == pytest.approx(0.4, rel=0.25)


@pytest.mark.parametrize("seed", [1, 4, 7])
def test_noisy_dead_time_within_tolerance(seed):
    m = fit(T, U, noisy(response(8.0, 1.5, delay=0.3), 0.05, seed), "delay", unit_deg=1.0,
            offset=False)
    assert m.gain == pytest.approx(8.0 * math.radians(1.0), rel=0.02)
    assert m.tau_s == pytest.approx(1.5, rel=0.05)
    assert m.delay_s == pytest.approx(0.3, rel=0.25)


@pytest.mark.parametrize("seed", [1, 2, 7])
def test_a_disturbance_is_fitted_as_an_input_offset_when_the_input_changes(seed):
    y = noisy(response(-13.75, 2.25, offset_rad=math.radians(1.5)), 0.02, seed)
    m = fit(T, U, y, "first", unit_deg=10.0)
    assert m.offset_deg == pytest.approx(1.5, abs=0.4)
    assert m.gain == pytest.approx(-13.75 * math.radians(10.0), rel=0.03)
