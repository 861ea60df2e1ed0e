"""``bridge.tools.identify.fit`` on synthetic responses of known models, clean and noisy, and
``arc-sitl identify`` on recorded KSP flights.

Stated tolerance (docs/thesis-study.md, "Identifying a plant from a log"): with white noise
of 5 % of the step's steady roll rate on every 100 Hz sample, the gain within 2 %, the time
constant within 5 %, a lag or dead time within 25 %; with the disturbance fitted as well (2 %
noise, 1 s before the step), the offset within 0.4 deg and the gain within 3 %. A clean fit is
within 1 % (the fit thins the samples to 800, which blurs the step's edge).

On a recorded KSP flight stepped at 5 s (docs/thesis-study.md, "Identification at fixed
conditions"), the lag fit gives the scenario's model: gain within 0.5 %, tau within 1 %, lag
within 5 %, the 1.5 deg disturbance within 0.02 deg. With the fin held from t = 0 the offset
is not fitted."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal

from bridge.tools.identify import MIN_OFFSET_SEPARATION, fit

from sitl_helpers import arc_sitl

T = np.arange(0.0, 20.0, 0.01)
U = np.where(T >= 1.0, math.radians(10.0), 0.0)  # a 10 deg step at 1 s


def response(gain_per_rad, tau, lag=None, delay=None, offset_rad=0.0, u=U):
    den = [tau, 1.0] if lag is None else np.polymul([tau, 1.0], [lag, 1.0])
    u = u + offset_rad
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


def step_at(t_s: float) -> np.ndarray:
    return np.where(T >= t_s, math.radians(10.0), 0.0)


KSP_GAIN = -2.4 / math.radians(10.0)  # the ksp scenario's model, per rad
KSP_DISTURBANCE = math.radians(1.5)


@pytest.mark.parametrize("first_sample", [0.0, 10.0])
def test_a_fin_held_from_the_start_does_not_fit_an_offset(first_sample):
    """The canonical unidentifiable experiment: only A (delta + d) shows, so the offset is
    left out, said so, and the gain is the one that explains the data without it."""
    u = np.full_like(T, math.radians(10.0))
    u[0] = math.radians(first_sample)
    y = response(KSP_GAIN, 2.25, lag=0.4, offset_rad=KSP_DISTURBANCE, u=u)
    m = fit(T, u, y, "lag", unit_deg=10.0)
    assert not m.offset_identifiable and not m.offset_fitted
    assert m.offset_separation < 0.01
    assert m.offset_deg == 0.0
    assert m.gain == pytest.approx(-2.4 * 11.5 / 10.0, rel=0.01)  # A (1 + d / delta)
    assert "cannot tell a disturbance from the gain" in m.offset_note()
    assert "cannot separate it" in m.describe()


def test_a_step_too_soon_after_the_start_does_not_fit_an_offset():
    u = step_at(0.2)
    y = response(KSP_GAIN, 2.25, lag=0.4, offset_rad=KSP_DISTURBANCE, u=u)
    assert not fit(T, u, y, "lag", unit_deg=10.0).offset_fitted


def test_the_separation_grows_with_the_neutral_stretch():
    seps = [fit(T, step_at(ts), response(-13.75, 2.25, u=step_at(ts)), "first",
                offset=False).offset_separation for ts in (0.1, 0.5, 1.0, 2.0, 5.0, 10.0)]
    assert seps == sorted(seps)
    assert seps[0] < MIN_OFFSET_SEPARATION < seps[2]


@pytest.mark.parametrize("seed", [1, 2, 7])
def test_a_step_after_a_neutral_stretch_separates_gain_and_disturbance(seed):
    u = step_at(5.0)
    y = noisy(response(KSP_GAIN, 2.25, lag=0.4, offset_rad=KSP_DISTURBANCE, u=u), 0.02, seed)
    m = fit(T, u, y, "lag", unit_deg=10.0)
    assert m.offset_identifiable and m.offset_fitted and m.offset_note() == ""
    assert m.offset_deg == pytest.approx(1.5, abs=0.2)
    assert m.gain == pytest.approx(-2.4, rel=0.03)


def test_no_offset_asked_is_not_fitted_even_when_identifiable():
    u = step_at(5.0)
    m = fit(T, u, response(KSP_GAIN, 2.25, u=u), "first", unit_deg=10.0, offset=False)
    assert m.offset_identifiable and not m.offset_fitted and m.offset_deg == 0.0


def test_a_fin_that_never_moves_is_refused():
    y = response(KSP_GAIN, 2.25, offset_rad=KSP_DISTURBANCE, u=np.zeros_like(T))
    with pytest.raises(ValueError, match="never left neutral"):
        fit(T, np.zeros_like(T), y, "first")


def test_json_states_the_rule():
    m = fit(T, U, response(-13.75, 2.25), "first", unit_deg=10.0)
    d = json.loads(json.dumps(m.to_json(), allow_nan=False))
    assert d["offset_identifiable"] is True and d["offset_fitted"] is True
    assert str(MIN_OFFSET_SEPARATION) in d["offset_rule"]
    assert 0.0 <= d["offset_separation"] <= 1.0


# --- recorded KSP flights ---------------------------------------------------------------


def ksp_open_loop(out, *extra: str):
    proc = arc_sitl("run", "--scenario", "ksp", "--controller", "open-loop", "--fin-deg", "10",
                    "--in-process", "--no-plot", "--out", str(out), *extra)
    assert proc.returncode == 0, proc.stderr
    return out / "flight.mcap"


def identify_json(log, *extra: str) -> tuple[dict, str]:
    proc = arc_sitl("identify", str(log), "--json", "--png", str(log.with_suffix(".png")),
                    *extra)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout), proc.stderr


@pytest.mark.integration
def test_identify_says_the_canonical_step_cannot_give_the_offset(tmp_path):
    """The README's experiment, the fin at 10 deg from t = 0: before, the default fit returned
    -4.89 per deg with a -9.4 deg offset at R^2 0.998 (the model is -0.24 per deg)."""
    d, err = identify_json(ksp_open_loop(tmp_path))
    assert d["offset_identifiable"] is False and d["offset_fitted"] is False
    assert d["offset_separation"] < 0.01 and d["offset_deg"] == 0.0
    assert "cannot tell a disturbance from the gain" in err and "--step-at" in err
    assert d["gain"] == pytest.approx(-0.24 * 1.15, rel=0.03)  # A (1 + d / delta)


@pytest.mark.integration
def test_identify_recovers_the_ksp_model_from_a_step_after_a_neutral_stretch(tmp_path):
    """``arc-sitl run --fin-deg 10 --step-at 5``: neutral for five seconds, the disturbance
    alone rolling the rocket, then the step; the lag fit gives the scenario's model."""
    d, err = identify_json(ksp_open_loop(tmp_path, "--step-at", "5"), "--lag", "--unit-deg",
                           "10")
    assert err == ""
    assert d["offset_identifiable"] is True and d["offset_fitted"] is True
    assert d["gain"] == pytest.approx(-2.4, rel=0.005)
    assert d["tau_s"] == pytest.approx(2.25, rel=0.01)
    assert d["lag_s"] == pytest.approx(0.4, rel=0.05)
    assert d["offset_deg"] == pytest.approx(1.5, abs=0.02)
    assert d["fit_r2"] > 0.9999
