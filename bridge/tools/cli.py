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

from bridge.tools import cli_study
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
    cli_study.add_parsers(sub)
    _log_parsers(sub)
    _more_parsers(sub)
    return ap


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


COMMANDS = {"run": _run_any, **cli_study.COMMANDS, "info": _info, "export": _export,
            "replay": _replay_any, "campaign": _campaign, "motor": _motor,
            "secrets": _secrets, "pty-link": _pty_link, "bench": _bench}


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # one handler per subcommand; each returns the exit code
    return COMMANDS[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
