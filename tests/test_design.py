"""The analytical PI design (thesis ch. 6.1) against hand-computed values, and its margins and
step figures against an independent computation with numpy and scipy."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal
from scipy.optimize import brentq

from bridge.tools.design import evaluate, gains, meeting, zeta_for

from sitl_helpers import arc_sitl

A, TAU, OS, TS = 811.5, 368.2, 7.0, 1.2  # the thesis's inputs


def test_formulas_give_the_hand_computed_gains():
    ln = math.log(0.07)
    zeta = -ln / math.sqrt(math.pi**2 + ln**2)  # 0.646082
    wn = 4 / (zeta * 1.2)  # 5.159301
    kp, ki, z, w = gains(A, TAU, OS, TS)
    assert z == pytest.approx(0.646082, abs=1e-6) and z == pytest.approx(zeta)
    assert w == pytest.approx(5.159301, abs=1e-6) and w == pytest.approx(wn)
    assert kp == pytest.approx((2 * 368.2 * zeta * wn - 1) / 811.5)
    assert (round(kp, 2), round(ki, 2)) == (3.02, 12.08)  # SPEC section 4
    assert zeta_for(5.0) == pytest.approx(0.690107, abs=1e-6)


def _loop(kp, ki):
    # L(s) = (kp s + ki) A / (s (tau s + 1))
    return np.polymul([kp, ki], [A]), np.polymul([1.0, 0.0], [TAU, 1.0])


def _independent_phase_margin(kp, ki):
    num, den = _loop(kp, ki)

    def mag(w):
        jw = 1j * w
        return abs(np.polyval(num, jw) / np.polyval(den, jw)) - 1.0
    wc = brentq(mag, 1e-3, 1e4)
    jw = 1j * wc
    return 180.0 + math.degrees(np.angle(np.polyval(num, jw) / np.polyval(den, jw))), wc


def _independent_overshoot(kp, ki):
    num, den = _loop(kp, ki)
    cl = signal.TransferFunction(num, np.polyadd(den, num))
    t, y = signal.step(cl, T=np.linspace(0, 30, 300001))
    return (y.max() - 1.0) * 100.0


@pytest.mark.parametrize(("kp", "ki"), [(None, None), (2.89, 1.877), (1.733, 0.4667)])
def test_margins_and_overshoot_agree_with_an_independent_computation(kp, ki):
    d = evaluate(A, TAU, OS, TS, kp, ki)
    pm, wc = _independent_phase_margin(d.kp, d.ki)
    assert d.phase_margin_deg == pytest.approx(pm, abs=0.05)
    assert d.phase_crossover_rad_s == pytest.approx(wc, rel=1e-3)
    assert math.isinf(d.gain_margin_db)  # the phase of a PI on a first-order lag stays > -180
    assert d.achieved_overshoot_pct == pytest.approx(_independent_overshoot(d.kp, d.ki),
                                                     abs=0.05)
    den = np.polyadd(*reversed(_loop(d.kp, d.ki)))
    assert sorted(np.roots(den), key=lambda p: (p.real, p.imag)) == pytest.approx(
        sorted(d.poles, key=lambda p: (p.real, p.imag)), rel=1e-6)


def test_the_zero_adds_overshoot_the_formulas_ignore_and_a_fix_is_offered():
    d = evaluate(A, TAU, OS, TS)
    assert d.achieved_overshoot_pct > 20.0 and not d.meets()
    fix = meeting(A, TAU, OS, TS)
    assert fix.achieved_overshoot_pct == pytest.approx(OS, abs=0.01)
    assert fix.kp == d.kp and fix.ki < d.ki
    assert fix.achieved_settling_s > d.achieved_settling_s  # bought with speed


def test_the_thesis_published_gains_achieve_its_overshoot_with_the_zero():
    d = evaluate(A, TAU, OS, TS, kp=2.89, ki=1.877)
    assert d.achieved_overshoot_pct == pytest.approx(7.0, abs=0.2)
    assert d.phase_margin_deg == pytest.approx(85.2, abs=1.5)  # the thesis: 85.2 deg


def test_design_command_json():
    proc = arc_sitl("design", "pi", "--gain", "811.5", "--tau", "368.2", "--overshoot", "7",
                    "--settling", "1.2", "--json")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    for key in ("kp", "ki", "phase_margin_deg", "gain_margin_db", "poles",
                "predicted_overshoot_pct", "achieved_overshoot_pct", "achieved_settling_s"):
        assert key in d
    assert d["gain_margin_db"] is None  # infinite
    assert d["meets_request"] is False and d["meeting_gains"]["ki"] < d["ki"]
    bad = arc_sitl("design", "pi", "--gain", "1", "--tau", "1", "--overshoot", "150",
                   "--settling", "1")
    assert bad.returncode == 2 and "overshoot must be between" in bad.stderr
