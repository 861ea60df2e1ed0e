"""``arc-sitl identify LOG.mcap``: fit the roll response to fin deflection in a recorded flight
(thesis ch. 4.3 and 5).

Model: ``p = G(s) (delta + d)`` with ``G(s) = A / (tau s + 1)``, optionally times a lag
``1 / (lag s + 1)`` (``--lag``) or a dead time ``exp(-delay s)`` (``--delay``). ``d`` is a
constant input offset that stands for the disturbance (the stabiliser offset or the
misalignment moment), fitted along. Input: the fin deflection the plant applied (the servo
position, ``arc/plant/truth``); output: the true roll rate. The fit minimises the simulation
error (``scipy.signal.lsim`` of the model against the recorded input, least squares), so an
open-loop step and any flight with enough excitation both work. Fit quality is R^2 of the
simulated against the recorded roll rate.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy import signal
from scipy.optimize import least_squares

from bridge import logs


@dataclass(frozen=True)
class RollModel:
    gain: float  # roll rate [rad/s] per input unit of fin deflection
    unit_deg: float  # the input unit [deg]
    tau_s: float
    lag_s: float | None
    delay_s: float | None
    offset_deg: float  # the disturbance, as a fin deflection
    fit_r2: float
    samples: int

    def to_json(self) -> dict:
        return asdict(self)

    def describe(self) -> str:
        extra = (f" / ({self.lag_s:.4g} s + 1)" if self.lag_s is not None else
                 f" exp(-{self.delay_s:.4g} s)" if self.delay_s is not None else "")
        return (f"G(s) = {self.gain:.5g} / ({self.tau_s:.5g} s + 1){extra}  rad/s per "
                f"{self.unit_deg:g} deg;  disturbance {self.offset_deg:.4g} deg;  "
                f"R^2 = {self.fit_r2:.6f} over {self.samples} samples")


def series(log: Path | logs.Log) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t [s], fin position [rad], true roll rate [rad/s] of a log (a path, or one read)."""
    rows = logs.truth_rows(log if isinstance(log, logs.Log) else logs.read(log))
    t = np.array([r.t_ns * 1e-9 for r in rows])
    u = np.array([r.fin_pos_rad for r in rows])
    y = np.array([r.roll_rate_rad_s for r in rows])
    return t, u, y


def _simulate(params, t, u, kind):
    gain, tau, offset = params[0], params[1], params[2]
    den = [tau, 1.0]
    if kind == "lag":
        den = np.polymul(den, [params[3], 1.0])
    uu = u + offset
    if kind == "delay":
        uu = np.interp(t - params[3], t, uu, left=uu[0])
    _, y, _ = signal.lsim(([gain], den), uu, t, X0=None)
    return y


MAX_FIT_SAMPLES = 800  # the fit simulates the model on every evaluation: keep it quick


def fit(t: np.ndarray, u: np.ndarray, y: np.ndarray, kind: str = "first",
        unit_deg: float = 1.0, offset: bool = True) -> RollModel:
    """Least-squares fit; ``kind`` is first, lag or delay. With ``offset`` False the
    disturbance is taken as zero. With a fin held constant from the start, only
    ``A (delta + d)`` is observable: then either fix the offset or give the fit an input that
    changes."""
    n = len(t)
    if n > MAX_FIT_SAMPLES:  # every k-th sample: lsim wants equal steps
        k = -(-n // MAX_FIT_SAMPLES)
        t, u, y = t[::k], u[::k], y[::k]
    span = t[-1] - t[0]
    dc = (y[-1] - y[0]) / (u[-1] - u[0]) if abs(u[-1] - u[0]) > 1e-9 else \
        (y[-1] / u[-1] if abs(u[-1]) > 1e-9 else 1.0)
    x0 = [dc, span / 10, 0.0] + ([span / 100] if kind in ("lag", "delay") else [])
    lo = [-np.inf, 1e-4, -1.0] + ([0.0] if kind in ("lag", "delay") else [])
    hi = [np.inf, 1e5, 1.0] + ([span / 2] if kind in ("lag", "delay") else [])
    if not offset:  # pin d at zero
        lo[2], hi[2] = -1e-12, 1e-12
    res = least_squares(lambda p: _simulate(p, t, u, kind) - y, x0, bounds=(lo, hi),
                        x_scale="jac")
    resid = res.fun
    r2 = 1.0 - float(np.sum(resid**2) / np.sum((y - y.mean()) ** 2))
    p = res.x
    unit = math.radians(unit_deg)
    return RollModel(gain=float(p[0] * unit), unit_deg=unit_deg, tau_s=float(p[1]),
                     lag_s=float(p[3]) if kind == "lag" else None,
                     delay_s=float(p[3]) if kind == "delay" else None,
                     offset_deg=math.degrees(float(p[2])), fit_r2=r2, samples=n)


def plot_fit(t, u, y, model: RollModel, kind: str, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    unit = math.radians(model.unit_deg)
    params = [model.gain / unit, model.tau_s, math.radians(model.offset_deg)]
    if kind == "lag":
        params.append(model.lag_s)
    if kind == "delay":
        params.append(model.delay_s)
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax[0].plot(t, y, label="recorded roll rate")
    ax[0].plot(t, _simulate(params, t, u, kind), "--", label="model")
    ax[0].set_ylabel("roll rate [rad/s]")
    ax[0].legend()
    ax[0].set_title(model.describe(), fontsize=8)
    ax[1].plot(t, np.degrees(u))
    ax[1].set_ylabel("fin [deg]")
    ax[1].set_xlabel("simulated time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
