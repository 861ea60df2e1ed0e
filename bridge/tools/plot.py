"""``flight.png``: the roll loop beside the flight it flew in, from the MCAP log."""

from __future__ import annotations

import math
from pathlib import Path

from bridge.tools.summary import read_log
from bridge.wire import contract as c


def plot_flight(mcap_path: Path, png_path: Path, max_fin_deg: float | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = read_log(mcap_path)
    topics, meta = log["topics"], log["meta"]
    truth = sorted(topics.get(c.KEY_TRUTH, []), key=lambda d: d["seq"])
    control = sorted(topics.get(c.KEY_FSW_CONTROL, []), key=lambda d: d["seq"])

    def col(rows, key, scale=1.0):
        return [(math.nan if r[key] is None else r[key] * scale) for r in rows]

    tt = [r["t_ns"] * 1e-9 for r in truth]
    tc = [r["t_ns"] * 1e-9 for r in control]
    fig, ax = plt.subplots(5, 1, figsize=(10, 12), sharex=True)
    ax[0].plot(tt, col(truth, "roll_rate_rad_s"), label="roll rate (truth)")
    if control:
        ax[0].plot(tc, col(control, "reference_rad_s"), "--", label="reference")
    ax[0].set_ylabel("roll rate [rad/s]")
    ax[0].legend(loc="upper right")
    deg = 180.0 / math.pi
    if control:
        ax[1].step(tc, col(control, "output_rad", deg), where="post", label="fin command")
    ax[1].plot(tt, col(truth, "fin_pos_rad", deg), alpha=0.7, label="fin position")
    if max_fin_deg:
        for s in (1, -1):
            ax[1].axhline(s * max_fin_deg, color="r", ls=":", lw=1)
    ax[1].set_ylabel("fin [deg]")
    ax[1].legend(loc="upper right")
    ax[2].plot(tt, col(truth, "altitude_m"))
    ax[2].set_ylabel("altitude [m]")
    ax[3].plot(tt, col(truth, "speed_m_s"))
    ax[3].set_ylabel("speed [m/s]")
    ax[4].plot(tt, col(truth, "qbar_pa", 1e-3))
    ax[4].set_ylabel("qbar [kPa]")
    ax[4].set_xlabel("simulated time [s]")
    for f in topics.get(c.KEY_FAULT, []):
        for a in ax:
            a.axvline(f["t_ns"] * 1e-9, color="purple", ls="--" if f["phase"] == "start"
                      else ":", lw=1)
        ax[0].annotate(f"{f['target']}:{f['kind']} {f['phase']}", (f["t_ns"] * 1e-9, 1.0),
                       xycoords=("data", "axes fraction"), rotation=90, va="top", fontsize=7,
                       color="purple")
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.suptitle(f"{meta.get('scenario', '')} / {meta.get('controller', '')} / "
                 f"{meta.get('mode', '')}")
    fig.tight_layout()
    fig.savefig(png_path, dpi=90)
    plt.close(fig)
