"""``arc-sitl``: the user-facing command.

    arc-sitl run                       fly the default scenario (three processes, lockstep)
    arc-sitl run --in-process          the same cores in one process, no Zenoh
    arc-sitl run --mode realtime       paced by the wall clock
    arc-sitl run --secure              TLS, passwords and access control on every Zenoh link
    arc-sitl secrets DIR               a secured flight's certificates, passwords, configs
    arc-sitl campaign FILE             dispersed flights on a Dask cluster, pass rates
    arc-sitl bench                     the speed figures, measured on this machine
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bridge.tools.launcher import LaunchError, RunOptions, run
from bridge.tools.summary import LogError, table, verdict_line
from bridge.wire import scenario as scn


def _run_parser(sub) -> None:
    from bridge.live import DEFAULT_HOST, DEFAULT_PORT
    from flightsw.laws.pid import ANTI_WINDUP_MODES
    from flightsw.laws.roll import PRESETS

    p = sub.add_parser("run", help="fly one SITL flight and summarise it",
                       description="Fly one SITL flight: plant-server, flightsw and arc-bridge "
                                   "as three processes over Zenoh (or --in-process).")
    p.add_argument("--scenario", default="vanguard",
                   help=f"built-in scenario ({', '.join(scn.builtin_names())}) or a TOML file")
    p.add_argument("--controller", default=None,
                   help="a controller of the scenario ([controllers.NAME]) or a preset of its "
                        f"law (the rocket's roll law: {', '.join(PRESETS)}); default the "
                        "scenario's [controller]")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="PATH=VALUE",
                   help="override a scenario value by its TOML path, the value parsed as TOML, "
                        "e.g. --set initial.theta_rad=-0.1 (repeatable)")
    p.add_argument("--anti-windup", choices=ANTI_WINDUP_MODES, default="conditional",
                   help="integrator protection of the controller (none shows the windup)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                   help="lockstep (default): as fast as the processes go, every sample "
                        "answered; realtime (default with a serial --hil line): paced by the "
                        "wall clock")
    p.add_argument("--in-process", action="store_true",
                   help="step plant and flight software in this process, without Zenoh")
    p.add_argument("--until", default=None, metavar="END",
                   help="end of the flight, one the vehicle has (the rocket: apogee or "
                        "landing; default: the scenario's)")
    p.add_argument("--imu-rate", type=int, default=None, metavar="HZ",
                   help="IMU sample rate, up to 1000 (default: the scenario's)")
    p.add_argument("--fin-deg", type=float, default=None, metavar="DEG",
                   help="with --controller open-loop: hold the fins at this deflection")
    p.add_argument("--step-at", type=float, default=None, metavar="S",
                   help="with --fin-deg: fins neutral until S seconds, then the step (the "
                        "experiment that tells a disturbance from the fins' gain)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault: TARGET:KIND@START[+DURATION][=VALUE], e.g. "
                        "gyro:stuck@5.0, servo:jam@8.0, imu:drop@6+0.5, gyro:noise@4+1=0.5 "
                        "(repeatable)")
    p.add_argument("--max-time", type=float, default=None, metavar="S",
                   help="stop after this much simulated time (default: the scenario's)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: a new folder under runs/)")
    p.add_argument("--port", type=int, default=None,
                   help="Zenoh ports PORT and PORT+1 on 127.0.0.1 (default: free ones)")
    p.add_argument("--mavlink-out", "--gcs", dest="mavlink_out", default=None, metavar="URL",
                   help="forward MAVLink to this pymavlink connection string, "
                        "e.g. udpout:127.0.0.1:14550")
    p.add_argument("--hil", default=None, metavar="LINE",
                   help="hardware in the loop: plant and bridge only, the flight computer on "
                        "this line flies (HIL_SENSOR out, fin commands back; docs/hil-protocol"
                        ".md): a serial DEVICE[:BAUD] (baud default 230400), e.g. "
                        "/dev/ttyUSB0:921600, or a socket, udpin:HOST:PORT or tcpin:HOST:PORT "
                        "(the flight software sends or connects; port 0: a free one), "
                        "udpout:HOST:PORT or tcp:HOST:PORT (it listens)")
    p.add_argument("--fsw-exec", default=None, metavar="COMMAND",
                   help="with --hil: start this flight computer once the line is open, "
                        "{url}, {host} and {port} replaced by its end of a socket line, e.g. "
                        "'flightsw/c/build/arc-fsw-c {url}'; its output goes to fsw-exec.log "
                        "and it is stopped at the end")
    p.add_argument("--print-gains", action="store_true",
                   help="print the scenario's controller gains and configuration (with "
                        "--controller, --anti-windup, --set) and fly nothing")
    p.add_argument("--hil-heartbeat-timeout", type=float, default=None, metavar="S",
                   help="with --hil: fins neutral when the flight computer's HEARTBEAT is "
                        "missing this long (default 3)")
    p.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                   help="MAVLink 2 signing on the ground-station and HIL links, key in FILE "
                        "(64 hex characters); a missing or empty file is an error")
    p.add_argument("--secure", action="store_true",
                   help="TLS with a certificate authority made for this run, a password per "
                        "process and an access-control list on every Zenoh link "
                        "(docs/security.md)")
    p.add_argument("--secrets", type=Path, default=None, metavar="DIR",
                   help="fly secured with the certificates and passwords that arc-sitl "
                        "secrets wrote to DIR instead of new ones (implies --secure)")
    p.add_argument("--foxglove", type=int, nargs="?", const=DEFAULT_PORT, default=None,
                   metavar="PORT",
                   help=f"watch the flight live: serve it over the Foxglove WebSocket protocol "
                        f"on PORT (default {DEFAULT_PORT}), the log's channels and schemas "
                        "(docs/running.md); not with --in-process")
    p.add_argument("--foxglove-host", default=DEFAULT_HOST, metavar="HOST",
                   help=f"with --foxglove: the address to listen on (default {DEFAULT_HOST}, "
                        "this machine only)")
    p.add_argument("--no-plot", dest="plot", action="store_false", help="skip flight.png")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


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


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("arc-sitl: interrupted", file=sys.stderr)
        return 130
    except LaunchError as exc:  # from a command that runs flights (bench, compare)
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 1


def build_parser() -> argparse.ArgumentParser:
    """``arc-sitl`` and its subcommands (``COMMANDS`` runs each)."""
    ap = argparse.ArgumentParser(prog="arc-sitl", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    _run_parser(sub)
    _study_parsers(sub)
    _log_parsers(sub)
    _more_parsers(sub)
    return ap


def _study_parsers(sub) -> None:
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


def _log_parsers(sub) -> None:
    """``replay``, ``info`` and ``export``: what is done with a log."""
    rp = sub.add_parser("replay", help="re-fly the flight software against a recorded flight")
    rp.add_argument("log", type=Path, help="an MCAP log of arc-sitl run")
    rp.add_argument("--verify", action="store_true",
                    help="compare every re-flown fin command with the recorded one; exit 1 "
                         "on the first difference")
    rp.add_argument("--controller", default=None,
                    help="fly this preset instead; c: the log's controller in the flight "
                         "computer's C law (flightsw/c, float32), to measure the difference")
    rp.add_argument("--gain", action="append", default=[], metavar="K=V",
                    help="override a gain, e.g. kp=3.5 (repeatable)")
    rp.add_argument("--out", type=Path, default=None, metavar="FILE.mcap",
                    help="write the recorded sensors and the re-flown commands to a new log")
    rp.add_argument("--publish", action="store_true",
                    help="republish the log on its Zenoh keys instead of re-flying it here")
    rp.add_argument("--speed", type=float, default=1.0,
                    help="with --publish: 1 the recorded pace, 10 ten times faster, 0 as fast "
                         "as subscribers accept")
    rp.add_argument("--only", action="append", default=None, metavar="KEY",
                    help="with --publish: only keys under this prefix, e.g. arc/plant "
                         "(repeatable)")
    from bridge.wire.zenoh_link import add_link_args

    add_link_args(rp)
    ip = sub.add_parser("info", help="channels, counts, time span and gaps of a log")
    ip.add_argument("log", type=Path)
    ip.add_argument("--json", action="store_true")
    ep = sub.add_parser("export", help="a log as MATLAB .mat or CSV")
    ep.add_argument("log", type=Path)
    ep.add_argument("--mat", type=Path, default=None, metavar="OUT.mat")
    ep.add_argument("--csv", type=Path, default=None, metavar="DIR")


def _more_parsers(sub) -> None:
    """``motor``, ``pty-link``, ``campaign``, ``secrets`` and ``bench``."""
    from bridge.tools import motor

    motor.add_args(sub.add_parser("motor", help="the figures of a RASP .eng thrust curve"))
    pl = sub.add_parser("pty-link", help="two linked pseudo-terminals, a serial cable for "
                                         "hardware in the loop without hardware")
    from bridge.tools.ptylink import add_args as add_pty_args

    add_pty_args(pl)
    from bridge.tools.campaign import command as campaign_command

    campaign_command.add_args(sub.add_parser(
        "campaign", help="a Monte Carlo campaign of dispersed flights on a Dask cluster",
        description="Fly every controller of a campaign file on the same dispersed flights, "
                    "on a local Dask cluster or a running one, and report pass rates.",
        epilog=f"example: {campaign_command.EXAMPLE}"))
    sp = sub.add_parser("secrets", help="write a secured flight's certificates, passwords "
                                        "and Zenoh configurations (one folder per node)")
    sp.add_argument("out", type=Path, help="folder to write (DIR/<node>/zenoh.json5, ...)")
    sp.add_argument("--host", action="append", default=[], metavar="NAME",
                    help="another host name or address the nodes are reached at, put in every "
                         "certificate (each node's own name, localhost and 127.0.0.1 always "
                         "are; repeatable)")
    sp.add_argument("--hil", action="store_true",
                    help="for a hardware-in-the-loop flight: plant-server and arc-bridge only, "
                         "and the bridge publishes the flight computer's commands")
    b = sub.add_parser("bench", help="measure the speed figures quoted in the README")
    b.add_argument("--runs", type=int, default=None,
                   help="flights per configuration (default 5; with --campaign 100)")
    b.add_argument("--json", action="store_true")
    b.add_argument("--quick", action="store_true",
                   help="the scenario's own loop rate only, not also the 1 kHz loop")
    b.add_argument("--crash", action="store_true",
                   help="instead: kill the recorder mid-flight and report what the log lost")
    b.add_argument("--campaign", action="store_true",
                   help="instead: a campaign's flights a minute on 1 and on 2 local workers, "
                        "and its overhead over the flight loop")
    b.add_argument("--foxglove", action="store_true",
                   help="instead: lockstep flights without and with run --foxglove, with and "
                        "without a subscribed client, and what serving costs")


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


def _info(args) -> int:
    """What is in a log."""
    import json

    from bridge.tools.info import format_info, info

    try:
        r = info(args.log)
    except LogError as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(r, indent=2) if args.json else format_info(r))
    return 0


def _export(args) -> int:
    """A log as .mat or CSV."""
    from bridge.tools.export import export_csv, export_mat

    if not args.mat and not args.csv:
        print("arc-sitl: export needs --mat OUT.mat and/or --csv DIR", file=sys.stderr)
        return 2
    try:
        if args.mat:
            names = export_mat(args.log, args.mat)
            print(f"wrote {args.mat}: {', '.join(names)}")
        if args.csv:
            files = export_csv(args.log, args.csv)
            print(f"wrote {len(files)} CSV files to {args.csv}")
    except (LogError, OSError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    return 0


def _replay_publish(args) -> int:
    """A log put back on Zenoh."""
    from bridge.republish import publish
    from bridge.wire.zenoh_link import LinkError

    if not args.listen and not args.connect:
        print("arc-sitl: --publish needs --connect or --listen ENDPOINT (with scouting off "
              "there is no one to publish to otherwise)", file=sys.stderr)
        return 2
    try:
        n = publish(args.log, args.listen, args.connect, args.speed, args.only,
                    args.wait_for, args.startup_timeout, args.zenoh_config)
    except (LogError, LinkError, OSError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    print(f"published {n} messages")
    return 0


def _replay(args) -> int:
    """A log re-flown, and --verify'd."""
    from bridge import replay
    from flightsw.c_law import CLawError

    controller, step_with = args.controller, None
    if controller == replay.C_LAW:  # the same controller, flown by the C law
        from flightsw.c_law import replay_step as step_with

        controller = None
    try:
        gains = replay.parse_gains(args.gain)
        flight = replay.read_flight(args.log)
        reflown = replay.refly(flight, controller, gains or None, step_with)
        if args.out:
            replay.write_reflown(flight, reflown, args.out, controller, gains,
                                 with_law=args.controller if step_with else "")
            print(f"wrote {args.out}")
    except (LogError, ValueError, OSError, CLawError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    if args.verify or not args.out:
        result = replay.verify(flight, reflown)
        print(replay.report(result, flight.truncated))
        return 0 if result.identical else 1
    return 0


def _secrets(args) -> int:
    """A secured flight's certificates and configurations."""
    from bridge.wire import security

    try:
        configs = security.make_secrets(args.out, security.flight_nodes(args.hil),
                                        args.host, hil=args.hil)
    except security.SecretsError as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    for node, path in configs.items():
        print(f"{node}: --zenoh-config {path}")
    return 0


def _bench(args) -> int:
    """The speed figures, or what a killed recorder loses."""
    import json

    from bridge.tools.bench import bench, bench_crash, format_bench

    if args.campaign:
        from bridge.tools.campaign import bench as campaign_bench

        r = campaign_bench.bench_campaign(args.runs or 100)
        print(json.dumps(r, indent=2) if args.json else campaign_bench.format_bench(r))
        return 0
    args.runs = 5 if args.runs is None else args.runs
    if args.runs < 1:
        print("arc-sitl: --runs must be at least 1", file=sys.stderr)
        return 2
    if args.foxglove:
        from bridge.tools.bench_live import bench_live, format_bench_live
        from bridge.tools.progress import shown

        r = bench_live(args.runs, progress=shown(args.json))
        print(json.dumps(r, indent=2) if args.json else format_bench_live(r))
        return 0
    if args.crash:
        r = bench_crash(args.runs)
        print(json.dumps(r, indent=2) if args.json else
              f"machine: {r['machine']}\n" + "\n".join(
                  f"{mode:9s} data lost when the recorder is killed: "
                  + ", ".join(f"{x:.3f}" for x in v) + " s (simulated)"
                  for mode, v in r["crash_loss_s"].items()))
        return 0
    from bridge.tools.progress import shown

    result = bench(args.runs, progress=shown(args.json),
                   rates=("100 Hz",) if args.quick else ("100 Hz", "1 kHz"))
    print(json.dumps(result, indent=2) if args.json else format_bench(result))
    return 0


def _print_gains(args) -> int:
    """The controller's gains, flying nothing."""
    import json

    from bridge.tools.gains import controller_gains, format_gains

    try:
        g = controller_gains(args.scenario, args.sets, args.controller, args.anti_windup)
    except (scn.ScenarioError, ValueError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(g, indent=2) if args.json else format_gains(g))
    return 0


def _run(args) -> int:
    """One flight and its summary."""
    from bridge.tools.launcher import default_mode

    mode = args.mode or default_mode(args.hil)
    opts = RunOptions(scenario=args.scenario, controller=args.controller,
                      anti_windup=args.anti_windup, mode=mode, hil=args.hil,
                      fsw_exec=args.fsw_exec,
                      hil_heartbeat_timeout=args.hil_heartbeat_timeout,
                      signing_key=args.signing_key, secure=args.secure,
                      secrets=args.secrets,
                      in_process=args.in_process, until=args.until, imu_rate=args.imu_rate,
                      max_time=args.max_time, fin_deg=args.fin_deg,
                      step_at=args.step_at, faults=args.fault,
                      out=args.out, port=args.port, mavlink_out=args.mavlink_out,
                      plot=args.plot, sets=args.sets, foxglove=args.foxglove,
                      foxglove_host=args.foxglove_host)
    from bridge.wire.signing import SigningKeyError

    try:
        result, out = run(opts)
    except SigningKeyError as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 2
    except (LaunchError, LogError, ValueError, OSError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 1
    if args.json:
        import json

        print(json.dumps(result, indent=2))
    else:
        print(table(result))
        print(f"\nwrote {out}/summary.json, flight.mcap" + (", flight.png" if args.plot
                                                             else ""))
        print(verdict_line(result))
    return 0


def _design(args) -> int:
    """``design schedule``, ``design lqr`` or ``design pi``."""
    return {"schedule": _design_schedule, "lqr": _design_lqr}.get(args.design_kind,
                                                                  _design_pi)(args)


def _replay_any(args) -> int:
    return (_replay_publish if args.publish else _replay)(args)


def _run_any(args) -> int:
    return (_print_gains if args.print_gains else _run)(args)


def _campaign(args) -> int:
    from bridge.tools.campaign import command as campaign_command

    return campaign_command.run_from_args(args)


def _motor(args) -> int:
    from bridge.tools import motor

    return motor.run_from_args(args)


def _pty_link(args) -> int:
    from bridge.tools.ptylink import run_from_args

    return run_from_args(args)


COMMANDS = {"run": _run_any, "compare": _compare, "identify": _identify, "design": _design,
            "info": _info, "export": _export, "replay": _replay_any, "campaign": _campaign,
            "motor": _motor, "secrets": _secrets, "pty-link": _pty_link, "bench": _bench}


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # one handler per subcommand; each returns the exit code
    return COMMANDS[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
