"""``arc-sitl design pi``: the thesis's analytical PI design for a first-order plant, and what
the closed loop it gives actually does (thesis ch. 6.1, SPEC section 4).

For ``G(s) = A / (tau s + 1)`` and ``C(s) = Kp + Ki / s`` the closed loop is second order
with a zero::

    zeta = -ln(OS/100) / sqrt(pi^2 + ln^2(OS/100)),   wn = 4 / (zeta Ts)
    Kp = (2 tau zeta wn - 1) / A,                      Ki = wn^2 tau / A

The formulas place the poles as a second-order system without a zero would need them; the
zero at ``-Ki/Kp`` adds overshoot. So the design reports the overshoot and settling time the
closed loop achieves (python-control's step response), and where the achieved overshoot
misses the request, searches the design overshoot that makes the achieved one meet it.
Margins and poles come from python-control as well.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import control
import numpy as np
from scipy import signal
from scipy.optimize import brentq

SETTLE_BAND = 0.02  # 2 % band, as the thesis's settling time


@dataclass(frozen=True)
class PiDesign:
    gain: float  # A
    tau_s: float
    overshoot_pct: float  # requested
    settling_s: float  # requested (2 % band)
    zeta: float
    wn_rad_s: float
    kp: float
    ki: float
    phase_margin_deg: float
    phase_crossover_rad_s: float  # gain crossover, where |L| = 1 and the phase margin is read
    gain_margin_db: float  # inf when the phase never reaches -180 deg
    poles: list[complex]
    predicted_overshoot_pct: float  # what the formulas assume
    achieved_overshoot_pct: float  # closed loop with its zero
    achieved_settling_s: float

    def meets(self, tol_pct: float = 0.5) -> bool:
        return abs(self.achieved_overshoot_pct - self.overshoot_pct) <= tol_pct

    def to_json(self) -> dict:
        d = asdict(self)
        d["poles"] = [[p.real, p.imag] for p in self.poles]
        d["gain_margin_db"] = None if math.isinf(self.gain_margin_db) else self.gain_margin_db
        return d


def zeta_for(overshoot_pct: float) -> float:
    ln = math.log(overshoot_pct / 100.0)
    return -ln / math.sqrt(math.pi**2 + ln**2)


def gains(gain: float, tau_s: float, overshoot_pct: float, settling_s: float
          ) -> tuple[float, float, float, float]:
    """(Kp, Ki, zeta, wn) by the thesis's formulas."""
    if not 0 < overshoot_pct < 100:
        raise ValueError(f"overshoot must be between 0 and 100 %, got {overshoot_pct}")
    if gain == 0 or tau_s <= 0 or settling_s <= 0:
        raise ValueError("gain must be non-zero, tau and settling time positive")
    zeta = zeta_for(overshoot_pct)
    wn = 4.0 / (zeta * settling_s)
    return (2 * tau_s * zeta * wn - 1) / gain, wn * wn * tau_s / gain, zeta, wn


def pi_controller(kp: float, ki: float) -> control.TransferFunction:
    """``Kp + Ki / s``."""
    return control.tf([kp, ki], [1.0, 0.0])


@dataclass(frozen=True)
class StepFigures:
    """A continuous closed loop's unit-step response."""

    overshoot_pct: float
    settling_s: float
    stable: bool
    peak_u_per_ref: float  # largest |controller output| per unit of reference step
    poles: list[complex]


def step_figures(kp: float, ki: float, plant: control.TransferFunction,
                 horizon_s: float) -> StepFigures:
    """Overshoot and settling of ``C P / (1 + C P)`` and the peak of ``C / (1 + C P)``."""
    closed = control.feedback(pi_controller(kp, ki) * plant, 1)
    poles = [complex(p) for p in closed.poles()]
    stable = all(p.real < 0 for p in poles)
    if not stable:
        return StepFigures(math.inf, math.inf, False, math.inf, poles)
    slowest = min(abs(p.real) for p in poles)
    t = np.linspace(0.0, max(horizon_s, 10.0 / slowest), 20001)
    _, y = control.step_response(closed, T=t)
    _, u = control.step_response(control.feedback(pi_controller(kp, ki), plant), T=t)
    final = float(control.dcgain(closed))
    return StepFigures(overshoot_pct=max(0.0, (float(np.max(y)) - final) / final * 100.0),
                       settling_s=settling_time(t, y, final) or math.inf, stable=True,
                       peak_u_per_ref=float(np.max(np.abs(u))), poles=poles)


def settling_time(t: np.ndarray, y: np.ndarray, final: float,
                  band: float = SETTLE_BAND) -> float | None:
    """The time after which ``y`` stays within ``band`` of ``final``; None if it is outside
    at the end."""
    outside = np.nonzero(np.abs(y - final) > band * abs(final))[0]
    if len(outside) == 0:
        return float(t[0])
    if outside[-1] == len(y) - 1:
        return None
    return float(t[outside[-1] + 1])


def loops(gain: float, tau_s: float, kp: float, ki: float):
    plant = control.tf([gain], [tau_s, 1.0])
    open_loop = pi_controller(kp, ki) * plant
    return open_loop, control.feedback(open_loop, 1)


def evaluate(gain: float, tau_s: float, overshoot_pct: float, settling_s: float,
             kp: float | None = None, ki: float | None = None) -> PiDesign:
    kp0, ki0, zeta, wn = gains(gain, tau_s, overshoot_pct, settling_s)
    kp = kp0 if kp is None else kp
    ki = ki0 if ki is None else ki
    open_loop, closed = loops(gain, tau_s, kp, ki)
    gm, pm, _w_phase, w_gain = control.margin(open_loop)  # w_gain: where |L| = 1
    fig = step_figures(kp, ki, control.tf([gain], [tau_s, 1.0]), 10 * settling_s)
    return PiDesign(
        gain=gain, tau_s=tau_s, overshoot_pct=overshoot_pct, settling_s=settling_s,
        zeta=zeta, wn_rad_s=wn, kp=kp, ki=ki,
        phase_margin_deg=float(pm), phase_crossover_rad_s=float(w_gain),
        gain_margin_db=float("inf") if gm is None or not np.isfinite(gm) else
        float(20 * math.log10(gm)),
        poles=[complex(p) for p in closed.poles()],
        predicted_overshoot_pct=overshoot_pct,
        achieved_overshoot_pct=fig.overshoot_pct,
        achieved_settling_s=fig.settling_s,
    )


def _overshoot_pct(gain: float, tau_s: float, kp: float, ki: float, settling_s: float) -> float:
    """The closed loop's step overshoot on ``evaluate``'s time grid, from the response's
    closed form ``y = 1 + sum N(p)/(p D'(p)) exp(p t)`` over the two poles: the same figure
    as python-control's step_info at a thousandth of its cost, for the root search."""
    num = np.array([gain * kp, gain * ki])
    den = np.array([tau_s, 1.0 + gain * kp, gain * ki])
    poles = np.roots(den)
    slowest = min(abs(r.real) for r in poles)
    t = np.linspace(0.0, max(10 * settling_s, 10.0 / slowest), 20001)
    if abs(poles[0] - poles[1]) < 1e-9 * abs(poles[0]):  # a double pole: no closed form here
        _, y = signal.step((num, den), T=t)
    else:
        dden = np.polyder(den)
        y = np.ones_like(t, dtype=complex)
        for p in poles:
            y += np.polyval(num, p) / (p * np.polyval(dden, p)) * np.exp(p * t)
        y = y.real
    return max(0.0, (float(np.max(y)) - 1.0) * 100.0)  # a PI loop settles at 1


def meeting(gain: float, tau_s: float, overshoot_pct: float, settling_s: float) -> PiDesign:
    """Gains whose closed loop, zero included, achieves the requested overshoot: Kp as the
    formulas give it (it sets the speed), Ki lowered until the overshoot is the one asked for.
    The price is settling time, which the result reports."""
    kp, ki_formula, _, _ = gains(gain, tau_s, overshoot_pct, settling_s)

    def miss(ki: float) -> float:
        return _overshoot_pct(gain, tau_s, kp, ki, settling_s) - overshoot_pct
    lo = ki_formula * 1e-2
    if miss(lo) > 0:
        raise ValueError("no PI with this Kp reaches so little overshoot")
    ki = brentq(miss, lo, ki_formula, xtol=1e-9 * ki_formula)
    return evaluate(gain, tau_s, overshoot_pct, settling_s, kp, ki)


def format_design(d: PiDesign, alt: PiDesign | None) -> str:
    gm = "inf" if math.isinf(d.gain_margin_db) else f"{d.gain_margin_db:.1f} dB"
    lines = [
        f"plant       {d.gain:g} / ({d.tau_s:g} s + 1);  request: {d.overshoot_pct:g} % "
        f"overshoot, {d.settling_s:g} s settling",
        f"zeta, wn    {d.zeta:.4f}, {d.wn_rad_s:.4f} rad/s",
        f"gains       Kp = {d.kp:.4f}, Ki = {d.ki:.4f}",
        f"margins     phase {d.phase_margin_deg:.1f} deg at {d.phase_crossover_rad_s:.2f} rad/s,"
        f" gain {gm}",
        "poles       " + ", ".join(f"{p.real:.4g}{p.imag:+.4g}j" for p in d.poles),
        f"achieved    {d.achieved_overshoot_pct:.2f} % overshoot (the formulas assume "
        f"{d.predicted_overshoot_pct:g} %), settling {d.achieved_settling_s:.3f} s",
    ]
    if alt is not None:
        lines.append(f"misses the request: the closed-loop zero adds overshoot. Gains that "
                     f"meet it: Kp = {alt.kp:.4f}, Ki = {alt.ki:.4f} "
                     f"({alt.achieved_overshoot_pct:.2f} %, settling "
                     f"{alt.achieved_settling_s:.3f} s)")
    return "\n".join(lines)
