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

Whether the offset can be told from the gain is decided from the data, before it is fitted.
With the fin held at one deflection from t = 0 it cannot: the roll rate shows only
``A (delta + d)``, and every pair on that line fits as well. The rule (``OFFSET_RULE``): fit
without the offset first; at that solution take the sensitivity of the simulated roll rate to
each parameter, one column per parameter scaled to unit length; the offset's *separation* is
the length of the part of its column that no combination of the other columns reproduces
(the sine of its angle to their span). In the linearised fit the offset's standard error is
1 / separation times what it would be were its effect independent of the others' (the square
root of its variance inflation factor). The offset is fitted only with a separation of at
least ``MIN_OFFSET_SEPARATION``, 0.05; otherwise the fit stays without it and says so
(``offset_identifiable`` false), and the gain is then ``A (1 + d / delta)``, right only if there
was no disturbance. The fin held from t = 0 gives about 0.001; a step after a neutral stretch
of about half a time constant or more (``arc-sitl run --fin-deg D --step-at T``) gives 0.05
and up. A fin that never leaves neutral is refused: there is no gain to fit.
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
    offset_fitted: bool
    offset_identifiable: bool  # by OFFSET_RULE
    offset_separation: float  # 0: the others' changes mimic the offset's, 1: none of it

    def to_json(self) -> dict:
        return dict(asdict(self), offset_rule=OFFSET_RULE)

    def offset_note(self) -> str:
        """Why the data cannot give the offset ("" when they can)."""
        if self.offset_identifiable:
            return ""
        return (f"the input cannot tell a disturbance from the gain (offset separation "
                f"{self.offset_separation:.2g} < {MIN_OFFSET_SEPARATION}): fitted without "
                "the offset, so the gain holds only if there was no disturbance; step the fin "
                "after a neutral stretch (arc-sitl run --fin-deg D --step-at T) to fit both")

    def describe(self) -> str:
        extra = (f" / ({self.lag_s:.4g} s + 1)" if self.lag_s is not None else
                 f" exp(-{self.delay_s:.4g} s)" if self.delay_s is not None else "")
        dist = (f"disturbance {self.offset_deg:.4g} deg" if self.offset_fitted else
                "disturbance taken as zero" + ("" if self.offset_identifiable else
                                               " (the input cannot separate it)"))
        return (f"G(s) = {self.gain:.5g} / ({self.tau_s:.5g} s + 1){extra}  rad/s per "
                f"{self.unit_deg:g} deg;  {dist};  "
                f"R^2 = {self.fit_r2:.6f} over {self.samples} samples")


def series(log: Path | logs.Log, topics=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t [s], fin position [rad], true roll rate [rad/s] of a log (a path, or one read);
    ``topics``, the flight's types, where the log does not carry its scenario."""
    rows = logs.truth_rows(log if isinstance(log, logs.Log) else logs.read(log), topics)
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
MIN_OFFSET_SEPARATION = 0.05  # its standard error at most 20 times an independent one's
OFFSET_RULE = (f"the offset is fitted when its sensitivity column, at the fit without it, has "
               f"at least {MIN_OFFSET_SEPARATION} of its unit length outside the span of the "
               f"other parameters' unit-scaled columns (offset_separation; its standard error "
               f"is then at most {1 / MIN_OFFSET_SEPARATION:g} times an independent one's)")
NEUTRAL_RAD = 1e-6  # a fin within this of zero all flight never moved


def fit(t: np.ndarray, u: np.ndarray, y: np.ndarray, kind: str = "first",
        unit_deg: float = 1.0, offset: bool = True) -> RollModel:
    """Least-squares fit; ``kind`` is first, lag or delay. With ``offset`` the disturbance is
    fitted too if the data can separate it (``OFFSET_RULE``); otherwise it is taken as zero."""
    n = len(t)
    if n > MAX_FIT_SAMPLES:  # every k-th sample: lsim wants equal steps
        k = -(-n // MAX_FIT_SAMPLES)
        t, u, y = t[::k], u[::k], y[::k]
    if n < 4:
        raise ValueError(f"{n} samples: too few to fit")
    if np.max(np.abs(u)) <= NEUTRAL_RAD:
        raise ValueError("the fin never left neutral: no response to fit a gain on (hold it "
                         "at a deflection: arc-sitl run --controller open-loop --fin-deg D)")
    span = t[-1] - t[0]
    dc = (y[-1] - y[0]) / (u[-1] - u[0]) if abs(u[-1] - u[0]) > 1e-9 else \
        (y[-1] / u[-1] if abs(u[-1]) > 1e-9 else 1.0)
    extra = kind in ("lag", "delay")
    x0 = [dc, span / 10, 0.0] + ([span / 100] if extra else [])
    lo = [-np.inf, 1e-4, -1.0] + ([0.0] if extra else [])
    hi = [np.inf, 1e5, 1.0] + ([span / 2] if extra else [])
    free = [0, 1] + ([3] if extra else [])  # the offset (index 2) waits for the rule

    def solve(idx, start):
        def resid(q):
            p = np.array(start, dtype=float)
            p[idx] = q
            return _simulate(p, t, u, kind) - y

        res = least_squares(resid, np.array(start)[idx], bounds=(np.array(lo)[idx],
                                                                   np.array(hi)[idx]),
                            x_scale="jac")
        p = np.array(start, dtype=float)
        p[idx] = res.x
        return p, res.fun

    p, resid = solve(free, x0)
    separation = offset_separation(p, t, u, kind, free)
    identifiable = separation >= MIN_OFFSET_SEPARATION
    if offset and identifiable:
        p, resid = solve(sorted(free + [2]), p)
    r2 = 1.0 - float(np.sum(resid**2) / np.sum((y - y.mean()) ** 2))
    unit = math.radians(unit_deg)
    return RollModel(gain=float(p[0] * unit), unit_deg=unit_deg, tau_s=float(p[1]),
                     lag_s=float(p[3]) if kind == "lag" else None,
                     delay_s=float(p[3]) if kind == "delay" else None,
                     offset_deg=math.degrees(float(p[2])), fit_r2=r2, samples=n,
                     offset_fitted=bool(offset and identifiable),
                     offset_identifiable=bool(identifiable), offset_separation=separation)


def offset_separation(p, t, u, kind, others) -> float:
    """The part of the offset's unit-scaled sensitivity column outside the span of the
    others' (the sine of the angle to their span): ``OFFSET_RULE``'s measure."""
    def column(i):
        q = np.array(p, dtype=float)
        q[i] += step[i]  # forward differences: a lag or delay may sit at its lower bound, 0
        c = (_simulate(q, t, u, kind) - base) / step[i]
        return c / (np.linalg.norm(c) or 1.0)

    base = _simulate(p, t, u, kind)
    # relative steps for gain and tau; 1e-6 rad of offset; a lag or delay against the span
    step = {0: 1e-6 * max(abs(p[0]), 1e-9), 1: 1e-6 * p[1], 2: 1e-6, 3: 1e-6 * (t[-1] - t[0])}
    others = np.column_stack([column(i) for i in others])
    d = column(2)
    coef, *_ = np.linalg.lstsq(others, d, rcond=None)
    return float(np.linalg.norm(d - others @ coef))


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
