"""``flight.png``: the control loop beside the flight it flew in, from the MCAP log.

The panels are the vehicle's (``VehicleSpec.panels``): series of the truth record
(``truth``), of the law's info record (``control``), or the commands sent (``commands``, the
field an actuator's index); ``name[i]`` is a component of a tuple field. Injected faults and
the vehicle's own events (staging, ...) are marked on every panel.
"""

from __future__ import annotations

import math
from pathlib import Path

from bridge.tools.summary import FlightLog
from bridge.wire import contract as c


def _series(flight: FlightLog, channel: str, field: str, scale: float):
    if channel == "truth":
        rows = flight.truth
        return [r.t_ns * 1e-9 for r in rows], [getattr(r, field) * scale for r in rows]
    rows = flight.control
    if channel == "commands":
        law = flight.scenario.law_spec
        return ([r.t_ns * 1e-9 for r in rows],
                [law.commands_of(r)[int(field)] * scale for r in rows])
    name, _, index = field.partition("[")  # "reference[0]": a component of a tuple field
    if index:  # (a law whose field is one number has it as its [0])
        i = int(index.rstrip("]"))
        return [r.t_ns * 1e-9 for r in rows], [
            (v[i] if isinstance(v := getattr(r, name), tuple) else v) * scale for r in rows]
    return [r.t_ns * 1e-9 for r in rows], [getattr(r, field) * scale for r in rows]


def _labels(marks) -> list[tuple[float, str, str]]:
    """One label per instant: marks at the same time (burnout and staging) are joined."""
    out: list[tuple[float, str, str]] = []
    for t, text, _ls, colour in sorted(marks, key=lambda m: m[0]):
        if out and abs(out[-1][0] - t) < 1e-9 and out[-1][2] == colour:
            out[-1] = (t, f"{out[-1][1]}, {text}", colour)
        else:
            out.append((t, text, colour))
    return out


def plot_flight(log: Path | FlightLog, png_path: Path) -> None:
    """``flight.png`` of a log (its path, or a ``FlightLog`` already read)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    flight = log if isinstance(log, FlightLog) else FlightLog(log)
    sc, meta = flight.scenario, flight.meta
    panels = sc.vehicle_spec.panels(sc)
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 2.4 * len(panels) + 0.5),
                             sharex=True, squeeze=False)
    ax = [a[0] for a in axes]
    for a, panel in zip(ax, panels, strict=True):
        for label, channel, field, scale, kind in panel.series:
            t, v = _series(flight, channel, field, scale)
            v = [math.nan if x is None else x for x in v]
            if not t:
                continue
            if kind == "step":
                a.step(t, v, where="post", label=label)
            else:
                a.plot(t, v, "--" if kind == "dash" else "-", label=label,
                       alpha=0.7 if kind == "line" and len(panel.series) > 1 else 1.0)
        if panel.limits:
            for s in (1, -1):
                a.axhline(s * panel.limits, color="r", ls=":", lw=1)
        a.set_ylabel(panel.ylabel)
        if len(panel.series) > 1:
            a.legend(loc="upper right")
    ax[-1].set_xlabel("simulated time [s]")
    marks = [(f.t_ns * 1e-9, f"{f.target}:{f.kind} {f.phase}", "--" if f.phase == "start"
              else ":", "purple") for f in flight.of(c.KEY_FAULT)]
    marks += [(e.t_ns * 1e-9, e.kind, "-.", "darkgreen") for e in flight.of(c.KEY_PLANT_EVENT)]
    for t, _text, ls, colour in marks:
        for a in ax:
            a.axvline(t, color=colour, ls=ls, lw=1)
    span = max((r.t_ns for r in flight.truth), default=1) * 1e-9 or 1.0
    last, side = -math.inf, 1
    for t, text, colour in _labels(marks):
        # a label close to the one before goes on the line's other side
        side = -side if t - last < 0.03 * span else 1
        ax[0].annotate(text, (t, 1.0), xycoords=("data", "axes fraction"), rotation=90,
                       va="top", ha="left" if side > 0 else "right", fontsize=7,
                       color=colour)
        last = t
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.suptitle(f"{meta.get('scenario', '')} / {meta.get('controller', '')} / "
                 f"{meta.get('mode', '')}")
    fig.tight_layout()
    fig.savefig(png_path, dpi=90)
    plt.close(fig)
