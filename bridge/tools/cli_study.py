"""``arc-sitl compare``, ``identify`` and ``design``: the controller studies, their options
and their handlers (``COMMANDS``, which ``bridge.tools.cli`` dispatches to). What they compute
is in ``compare``, ``identify``, ``fixed_runs``, ``schedule``, ``design_lqr`` and
``design_fly``; each is imported when its command runs."""

from __future__ import annotations

import sys
from pathlib import Path

from bridge.tools.launcher import LaunchError
from bridge.tools.summary import LogError
from bridge.wire import scenario as scn


def add_parsers(sub) -> None:
    """``compare``, ``identify`` and ``design``: the controller studies."""
    cp = sub.add_parser("compare", help="a scenario's controller study ([[study]]): one "
                                        "flight per controller, their figures side by side")
    cp.add_argument("--scenario", default="ksp",
                    help="a scenario with a [[study]] (ksp: P, PD, PI, PID; vanguard: the "
                         "three PI designs; pendulum, cart-pendulum, booster) or a TOML file")
    cp.add_argument("--controllers", default=None,
                    help="comma-separated controllers or presets instead of the study")
    cp.add_argument("--set", dest="sets", action="append", default=[], metavar="PATH=VALUE",
                    help="override a scenario value in every flight (as arc-sitl run --set)")
    cp.add_argument("--out", type=Path, default=Path("runs") / "compare",
                    help="where compare.json and compare.png go")
    cp.add_argument("--json", action="store_true", help="print the results as JSON")
    idp = sub.add_parser("identify", help="fit the roll response to fin deflection in a log")
    idp.add_argument("log", type=Path, nargs="?", default=None,
                     help="the log (or --fixed-points)")
    idp.add_argument("--fixed-points", action="store_true",
                     help="instead of a log: fly the plant frozen at the thesis's six table "
                          "points (table 4.1), step the fins and identify each run (table 4.2)")
    idp.add_argument("--scenario", default="vanguard", help="with --fixed-points")
    idp.add_argument("--out-dir", type=Path, default=None,
                     help="with --fixed-points: where the runs' logs go (default: runs/...)")
    form = idp.add_mutually_exclusive_group()
    form.add_argument("--lag", action="store_true", help="A / ((tau s + 1)(lag s + 1))")
    form.add_argument("--delay", action="store_true", help="A exp(-delay s) / (tau s + 1)")
    idp.add_argument("--unit-deg", type=float, default=1.0,
                     help="express the gain per this many degrees of fin (thesis: 5 or 10)")
    idp.add_argument("--no-offset", dest="offset", action="store_false",
                     help="take the disturbance as zero (done anyway, and said, when the input "
                          "cannot separate it: a fin held at one deflection from the start)")
    idp.add_argument("--png", type=Path, default=None, help="plot of data against model")
    idp.add_argument("--json", action="store_true")
    dp = sub.add_parser("design", help="controller design for an identified plant")
    dsub = dp.add_subparsers(dest="design_kind", required=True)
    dpi = dsub.add_parser("pi", help="the thesis's analytical PI design for A / (tau s + 1)",
                          description="The thesis's PI design on A / (tau s + 1), given or "
                                      "identified from a log; --fly flies it as a reference "
                                      "step in SITL and measures it.")
    dpi.set_defaults(print_usage=dpi.print_usage)  # its own errors show its usage
    plant = dpi.add_mutually_exclusive_group(required=True)
    plant.add_argument("--gain", type=float, help="A: roll rate [rad/s] per --unit-deg of fin")
    plant.add_argument("--from-log", type=Path, metavar="LOG.mcap",
                       help="identify A and tau from this flight (as arc-sitl identify)")
    dpi.add_argument("--tau", type=float, help="tau [s] (with --gain)")
    dpi.add_argument("--overshoot", type=float, required=True, help="OS [%%]")
    dpi.add_argument("--settling", type=float, required=True, help="Ts, 2 %% band [s]")
    dpi.add_argument("--unit-deg", type=float, default=None, metavar="D",
                     help="A is per D deg of fin (default: the unit the scenario's controller "
                          "preset commands, 10 deg for ksp, 1 rad for vanguard)")
    form = dpi.add_mutually_exclusive_group()
    form.add_argument("--lag", action="store_true", help="with --from-log: fit a lag too")
    form.add_argument("--delay", action="store_true", help="with --from-log: fit a dead time")
    dpi.add_argument("--no-offset", dest="offset", action="store_false",
                     help="with --from-log: take the disturbance as zero (a fin held at one "
                          "deflection from the start)")
    dpi.add_argument("--fly", action="store_true",
                     help="fly the designed gains as a roll-rate reference step in a lockstep "
                          "SITL run and measure overshoot and settling")
    dpi.add_argument("--scenario", default=None, metavar="NAME|FILE",
                     help="with --fly: the scenario to fly (default: the log's)")
    dpi.add_argument("--meeting", action="store_true",
                     help="with --fly: fly the gains that meet the request when the formulas' "
                          "miss it")
    dpi.add_argument("--step", type=float, default=None, metavar="RAD_S",
                     help="with --fly: the reference step (default: sized so the fins reach "
                          "half their limit)")
    dpi.add_argument("--in-process", action="store_true",
                     help="with --fly: one process, no Zenoh")
    dpi.add_argument("--out", type=Path, default=None, metavar="DIR",
                     help="with --fly: output folder (default: a new folder under runs/)")
    dpi.add_argument("--no-plot", dest="plot", action="store_false",
                     help="with --fly: skip flight.png")
    dpi.add_argument("--json", action="store_true")
    dlq = dsub.add_parser("lqr", help="the state-feedback design of a scenario: linear model, "
                                      "K, poles, controllability and observability",
                          description="The LQR a scenario's controller flies: the vehicle's "
                                      "equations linearised at its operating point (or the "
                                      "source document's printed model), K, the closed-loop "
                                      "poles and the ranks.")
    dlq.add_argument("--scenario", required=True, help="a scenario whose controller is lqr")
    dlq.add_argument("--controller", default=None, metavar="NAME",
                     help="one of the scenario's [controllers.NAME] (default: [controller])")
    dlq.add_argument("--discrete", action="store_true",
                     help="dlqr on the model discretised at the control rate (zoh)")
    dlq.add_argument("--paper-model", action="store_true",
                     help="the source document's printed A and B instead of our linearisation")
    dlq.add_argument("--measure", default=None, metavar="STATES",
                     help="comma-separated states to check the observability from (default: "
                          "the controller's)")
    dlq.add_argument("--pid-pole", type=float, default=None, metavar="P",
                     help="also the PID whose closed loop has the LQR's poles and -P")
    dlq.add_argument("--set", dest="sets", action="append", default=[], metavar="PATH=VALUE",
                     help="override a scenario value (as arc-sitl run --set)")
    dlq.add_argument("--json", action="store_true")
    dsc = dsub.add_parser("schedule", help="a PI gain schedule over dynamic pressure, one "
                                           "design per identified fixed-condition point")
    dsc.add_argument("--points", type=Path, default=None, metavar="FILE.json",
                     help="the output of 'arc-sitl identify --fixed-points --json' (default: "
                          "fly and identify the points now)")
    dsc.add_argument("--scenario", default="vanguard", help="without --points: whose points")
    dsc.add_argument("--overshoot", type=float, required=True, help="OS [%%] at every point")
    dsc.add_argument("--settling", type=float, required=True, help="Ts [s] at every point")
    dsc.add_argument("--formulas", action="store_true",
                     help="the thesis's formulas as they are (default: gains that meet the "
                          "overshoot with the closed-loop zero included)")
    dsc.add_argument("--json", action="store_true")


def _compare(args) -> int:
    """A scenario's controller study."""
    import json

    from bridge.tools.compare import compare
    from bridge.tools.compare import table as compare_table
    from bridge.tools.progress import shown

    try:
        names = tuple(args.controllers.split(",")) if args.controllers else None
        results = compare(args.scenario, args.out, names, args.sets, shown(args.json))
    except (LaunchError, ValueError, OSError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(results, indent=2) if args.json else compare_table(results))
    return 0


def _identify(args) -> int:
    """A fit of the roll response in a log (or at the fixed points)."""
    import json

    from bridge.tools.identify import fit, plot_fit, series

    if args.fixed_points:
        return _identify_fixed(args)
    if args.log is None:
        print("arc-sitl: identify needs a log (or --fixed-points)", file=sys.stderr)
        return 2
    kind = "lag" if args.lag else "delay" if args.delay else "first"
    try:
        t, u, y = series(args.log)
        model = fit(t, u, y, kind, args.unit_deg, args.offset)
    except (LogError, ValueError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    if args.offset and model.offset_note():
        print(f"arc-sitl: {model.offset_note()}", file=sys.stderr)
    png = args.png or args.log.with_name(args.log.stem + "-identified.png")
    plot_fit(t, u, y, model, kind, png)
    print(json.dumps(model.to_json(), indent=2) if args.json else
          f"{model.describe()}\nwrote {png}")
    return 0


def _identify_fixed(args) -> int:
    import json

    from bridge.tools.fixed_runs import average, identify_points, table
    from bridge.tools.launcher import default_out_dir
    from bridge.tools.progress import shown
    from bridge.wire import scenario as scn

    try:
        sc = scn.load(args.scenario)
        out_dir = args.out_dir or default_out_dir(f"{sc.name}-fixed-points")
        results = identify_points(sc, out_dir, progress=shown(args.json))
    except (scn.ScenarioError, ValueError, OSError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    if args.json:
        a, tau = average(results)
        print(json.dumps({"points": [r.to_json() for r in results],
                          "average": {"gain": a, "tau_s": tau,
                                      "unit_deg": results[0].model.unit_deg}}, indent=2))
    else:
        print(table(results))
        print(f"logs in {out_dir}")
    return 0


def _design(args) -> int:
    """``design schedule``, ``design lqr`` or ``design pi``."""
    return {"schedule": _design_schedule, "lqr": _design_lqr}.get(args.design_kind,
                                                                  _design_pi)(args)


def _design_pi(args) -> int:
    """The thesis's PI design, and --fly it."""
    import json

    from bridge.tools.design_fly import design_pi, format_run
    from bridge.tools.progress import shown

    def usage(msg: str) -> int:
        args.print_usage(sys.stderr)
        print(f"arc-sitl design pi: error: {msg}", file=sys.stderr)
        return 2

    if args.gain is not None and args.tau is None:
        return usage("--gain needs --tau")
    if args.from_log is not None and args.tau is not None:
        return usage("--tau goes with --gain; with --from-log the log gives tau")
    if args.from_log is None and (args.lag or args.delay or not args.offset):
        return usage("--lag, --delay and --no-offset go with --from-log")
    if not args.fly:
        given = [f for f, v in (("--scenario", args.scenario), ("--meeting", args.meeting),
                                ("--step", args.step), ("--in-process", args.in_process),
                                ("--out", args.out)) if v]
        if given:
            return usage(f"{', '.join(given)} go with --fly")
    elif args.from_log is None and args.scenario is None:
        return usage("--fly with --gain/--tau needs --scenario (the plant to fly on)")
    if args.step is not None and not args.step > 0:
        return usage(f"--step must be positive, got {args.step}")
    try:
        r = design_pi(args.gain, args.tau, args.overshoot, args.settling, args.unit_deg,
                      args.from_log, "lag" if args.lag else "delay" if args.delay else
                      "first", args.offset, args.scenario, args.fly, args.meeting,
                      args.step, args.out, args.in_process, args.plot,
                      shown(args.json))
    except (LaunchError, LogError, ValueError, OSError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(r.to_json(), indent=2) if args.json else format_run(r))
    return 0


def _design_lqr(args) -> int:
    import json

    from bridge.tools.design_lqr import DesignError, design, table

    try:
        sc = scn.load(args.scenario, args.sets)
        d = design(sc, args.controller, args.discrete, args.paper_model,
                   args.measure.split(",") if args.measure else None, args.pid_pole)
    except (scn.ScenarioError, DesignError, ValueError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(d, indent=2) if args.json else table(d))
    return 0


def _design_schedule(args) -> int:
    import json
    import tempfile

    from bridge.tools.fixed_runs import identify_points
    from bridge.tools.progress import shown
    from bridge.tools.schedule import (
        design_schedule,
        load_points,
        points_from_identification,
        table,
        toml_lines,
    )
    from bridge.wire import scenario as scn

    try:
        if args.points is not None:
            points = load_points(args.points)
        else:
            with tempfile.TemporaryDirectory() as tmp:
                found = identify_points(scn.load(args.scenario), Path(tmp),
                                        progress=shown(args.json))
            points = points_from_identification({"points": [r.to_json() for r in found]})
        rows = design_schedule(points, args.overshoot, args.settling, args.formulas)
    except (scn.ScenarioError, ValueError, OSError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    if args.json:
        from dataclasses import asdict

        print(json.dumps({"points": [asdict(r) for r in rows], "overshoot_pct": args.overshoot,
                          "settling_s": args.settling}, indent=2))
    else:
        print(table(rows, args.overshoot, args.settling))
        print("\n[controller] fields for a scenario:\n" + toml_lines(rows))
    return 0


COMMANDS = {"compare": _compare, "identify": _identify, "design": _design}
