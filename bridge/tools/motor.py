"""``arc-sitl motor FILE.eng``: what the plant reads from a RASP thrust curve, the figures a
rocketry tool shows for it (total impulse, burn time, average and peak thrust, masses, the
NAR/ISO class letter), and with ``--png`` the curve."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from plant_server.motor import EngFileError, ThrustCurve, impulse_class, read_eng


def figures(curve: ThrustCurve) -> dict:
    impulse = curve.total_impulse_ns()
    peak = curve.peak_thrust_n
    return {
        "name": curve.name, "manufacturer": curve.manufacturer,
        "diameter_mm": curve.diameter_mm, "length_mm": curve.length_mm,
        "motor_class": impulse_class(impulse), "total_impulse_ns": impulse,
        "burn_time_s": curve.burn_time_s, "average_thrust_n": curve.average_thrust_n(),
        "peak_thrust_n": peak, "peak_time_s": curve.times_s[curve.thrusts_n.index(peak)],
        "propellant_kg": curve.propellant_kg, "total_kg": curve.total_kg,
        "points": len(curve.times_s) - 1, "origin_written": curve.origin_written,
    }


def format_figures(f: dict) -> str:
    return "\n".join([
        f"{f['name']} ({f['manufacturer']}), {f['diameter_mm']:g} x {f['length_mm']:g} mm",
        f"class            {f['motor_class']}",
        f"total impulse    {f['total_impulse_ns']:.6g} N s",
        f"burn time        {f['burn_time_s']:.6g} s (the last point)",
        f"average thrust   {f['average_thrust_n']:.6g} N (impulse / burn time)",
        f"peak thrust      {f['peak_thrust_n']:.6g} N at {f['peak_time_s']:.6g} s",
        f"propellant mass  {f['propellant_kg']:.6g} kg",
        f"total mass       {f['total_kg']:.6g} kg",
        f"points           {f['points']} after the implicit (0, 0)",
    ])


def plot_curve(curve: ThrustCurve, f: dict, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(curve.times_s, curve.thrusts_n, "o-", ms=3)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("thrust [N]")
    ax.set_title(f"{f['name']}: class {f['motor_class']}, {f['total_impulse_ns']:.5g} N s, "
                 f"{f['burn_time_s']:.4g} s, average {f['average_thrust_n']:.5g} N")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("eng", type=Path, metavar="FILE.eng", help="a RASP thrust-curve file")
    p.add_argument("--png", type=Path, default=None, metavar="OUT.png", help="plot the curve")
    p.add_argument("--json", action="store_true")


def run_from_args(args: argparse.Namespace) -> int:
    try:
        curve = read_eng(args.eng)
        f = figures(curve)
    except (EngFileError, ValueError, OSError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    if curve.origin_written:
        print(f"arc-sitl: note: {args.eng.name} writes the implicit (0, 0) point, which RASP "
              "says to leave out (RocketPy then reads a NaN impulse)", file=sys.stderr)
    if args.png:
        plot_curve(curve, f, args.png)
    print(json.dumps(f, indent=2) if args.json else format_figures(f)
          + (f"\nwrote {args.png}" if args.png else ""))
    return 0
