"""``arc-sitl design schedule``: a PI gain schedule over dynamic pressure from identified points.

The thesis left gain scheduling as future work: its roll model changes by a factor of ten
in A / tau through the flight, and one PI designed on an average is far too strong at burnout
(the loop limit-cycles between the fin stops) and weak near apogee. Here every identified
point (``arc-sitl identify --fixed-points``: the thesis's table 4.1 conditions flown through
the plant) gets its own analytical design (``bridge.tools.design``) for the same overshoot and
settling request; the flight software interpolates the gains over the pitot's dynamic
pressure (``flightsw.laws.pid.GainSchedule``).

By default each point takes the gains that meet the request with the closed-loop zero
included (``design.meeting``); ``formulas=True`` takes the thesis's formulas as they are.
The design is on ``|A|`` in rad/s per rad of fin: the sign is the flight software's sign
correction, and the Vanguard presets command radians.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from bridge.tools.design import evaluate, meeting
from flightsw.laws.pid import GainSchedule


@dataclass(frozen=True)
class SchedulePoint:
    qbar_pa: float
    gain_per_rad: float  # |A|, rad/s per rad
    tau_s: float
    kp: float
    ki: float
    achieved_overshoot_pct: float
    achieved_settling_s: float


def points_from_identification(doc: dict) -> list[tuple[float, float, float]]:
    """(qbar, |A| per rad, tau) from the JSON of ``identify --fixed-points --json``."""
    try:
        out = []
        for p in doc["points"]:
            m = p["model"]
            out.append((float(p["qbar_pa"]), abs(float(m["gain"])) / math.radians(
                float(m["unit_deg"])), float(m["tau_s"])))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"not the output of 'arc-sitl identify --fixed-points --json': "
                         f"{exc!r}") from None
    if len(out) < 2:
        raise ValueError("a schedule needs two identified points or more")
    return sorted(out)


def design_schedule(points: list[tuple[float, float, float]], overshoot_pct: float,
                    settling_s: float, formulas: bool = False) -> list[SchedulePoint]:
    rows = []
    for qbar, a, tau in sorted(points):
        d = evaluate(a, tau, overshoot_pct, settling_s)
        if not formulas and not d.meets():
            d = meeting(a, tau, overshoot_pct, settling_s)
        rows.append(SchedulePoint(qbar, a, tau, d.kp, d.ki, d.achieved_overshoot_pct,
                                  d.achieved_settling_s))
    return rows


def as_schedule(rows: list[SchedulePoint]) -> GainSchedule:
    return GainSchedule(tuple(r.qbar_pa for r in rows), tuple(r.kp for r in rows),
                        tuple(r.ki for r in rows))


def toml_lines(rows: list[SchedulePoint]) -> str:
    """The schedule as a scenario's [controller] fields."""
    def arr(xs):
        return "[" + ", ".join(f"{x:.6g}" for x in xs) + "]"
    s = as_schedule(rows)
    return (f"schedule_qbar_pa = {arr(s.qbar_pa)}\nschedule_kp = {arr(s.kp)}\n"
            f"schedule_ki = {arr(s.ki)}")


def table(rows: list[SchedulePoint], overshoot_pct: float, settling_s: float) -> str:
    lines = [f"PI schedule for {overshoot_pct:g} % overshoot, {settling_s:g} s settling at "
             f"every point (gains in rad of fin per rad/s)",
             f"{'qbar Pa':>8} {'|A| /rad':>10} {'tau s':>8} {'Kp':>9} {'Ki':>9} "
             f"{'OS %':>6} {'Ts s':>6}"]
    for r in rows:
        lines.append(f"{r.qbar_pa:>8.0f} {r.gain_per_rad:>10.0f} {r.tau_s:>8.1f} "
                     f"{r.kp:>9.5f} {r.ki:>9.5f} {r.achieved_overshoot_pct:>6.2f} "
                     f"{r.achieved_settling_s:>6.2f}")
    return "\n".join(lines)


def load_points(path: Path) -> list[tuple[float, float, float]]:
    return points_from_identification(json.loads(path.read_text()))
