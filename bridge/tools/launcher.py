"""``arc-sitl run``: start plant-server, flightsw and arc-bridge as three OS processes wired
over Zenoh on loopback, watch them, and summarise the flight from its log.

Wiring (no router, no discovery; the same in ``docker/compose.yaml``)::

    plant-server  listens  tcp/127.0.0.1:P
    flightsw      listens  tcp/127.0.0.1:P+1, connects to P
    arc-bridge    connects to P and P+1

Start-up order is enforced by liveliness tokens, not by sleeping: flightsw waits for the bridge,
and the plant publishes its first sample only once it sees both.

``--secure``: the same wiring over ``tls/`` endpoints, each process started with its own
``--zenoh-config`` from ``bridge.wire.security`` (mutual TLS with a certificate authority made
for this run, a password per process, an access-control list). The secrets live in a private
temporary folder that is deleted when the run ends; nothing of them reaches the output folder.
``--secrets DIR`` flies with the secrets of ``arc-sitl secrets DIR`` instead (so a peer of the
operator's can join the flight with one of its identities).

Hardware in the loop (``--hil LINE``): plant-server and arc-bridge only; the flight computer on
the line (a serial device, or a socket: ``udpin:``, ``tcpin:``, ``udpout:``, ``tcp:``) is the
flight software. The bridge announces itself once the flight computer's first HEARTBEAT has
come, so the flight starts then. Over a serial line the run is in real time by default, over a
socket in lockstep (``default_mode``); either mode works on either line. The bridge is on the
loop's path there, so it runs at normal priority.

``--fsw-exec COMMAND`` starts that flight computer too (``bridge.tools.fsw_exec``): once the
bridge says its line is open, with ``{url}``, ``{host}`` and ``{port}`` in the command replaced
by the other end of the line (the bridge's ``udpin:0.0.0.0:0`` becomes ``udpout:127.0.0.1:<the
port it got>``); its output goes to ``fsw-exec.log``; at the end it is stopped.
"""

from __future__ import annotations

import dataclasses
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from bridge.wire import contract as c
from bridge.wire import scenario as scn

FSW_EXEC = "fsw-exec"  # the name of the --fsw-exec process, of its log and in the summary


class LaunchError(RuntimeError):
    """A run that could not start or did not finish; the message is one line for the user."""


@dataclass
class RunOptions:
    scenario: str = "vanguard"
    controller: str | None = None
    anti_windup: str = "conditional"
    mode: str = "lockstep"
    in_process: bool = False
    until: str | None = None
    imu_rate: int | None = None
    max_time: float | None = None
    fin_deg: float | None = None
    step_at: float | None = None  # with fin_deg: neutral until this time [s]
    faults: list[str] = field(default_factory=list)
    out: Path | None = None
    port: int | None = None
    mavlink_out: str | None = None
    hil: str | None = None  # the flight computer's line: DEVICE[:BAUD], udpin:HOST:PORT, ...
    fsw_exec: str | None = None  # with hil: the flight computer's command, started here
    hil_heartbeat_timeout: float | None = None
    signing_key: Path | None = None  # MAVLink 2 signing on the bridge's MAVLink links
    secure: bool = False  # TLS, authentication and access control on the Zenoh links
    secrets: Path | None = None  # with secure: fly with these (arc-sitl secrets), not new ones
    foxglove: int | None = None  # serve the flight live on this port (bridge.live)
    foxglove_host: str = "127.0.0.1"
    plot: bool = True
    sets: list[str] = field(default_factory=list)  # --set PATH=VALUE scenario overrides
    extra: dict[str, list[str]] = field(default_factory=dict)  # more flags per node


def port_free(port: int, host: str = "127.0.0.1") -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def ephemeral_low() -> int:
    """The lowest port the kernel hands out by itself (a bind to port 0, the source port of an
    outgoing connection); 32768 where the system does not say."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_ports(n: int, rng: random.Random | None = None) -> list[int]:
    """n consecutive ports, free now, at a random place in the upper half of the ports below
    the kernel's ephemeral range. A port the kernel had handed out could be taken as the source
    of any process's outgoing connection between this choice and the node's bind ("Address
    already in use"); these it never hands out by itself."""
    top = ephemeral_low()
    low = max(1024, top // 2)
    rng = rng or random.Random()
    for _ in range(1000):
        base = rng.randrange(low, top - n + 1)
        if all(port_free(p) for p in range(base, base + n)):
            return list(range(base, base + n))
    raise LaunchError(f"no {n} consecutive free ports in {low}-{top - 1} on 127.0.0.1")


def default_out_dir(sc_name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{stamp}-{sc_name}"
    out, i = base, 1
    while out.exists():
        i += 1
        out = Path(f"{base}-{i}")
    return out


HIL_STARTUP_S = 60  # how long a HIL run waits for the flight computer's first HEARTBEAT


def default_mode(hil: str | None) -> str:
    """Lockstep, except on a serial line: a flight computer there keeps the wall clock's
    pace; flight software on a socket is compiled for the host, as a PX4 SITL build."""
    if hil:
        from bridge.wire.hil_protocol import HilError, parse_link

        try:
            return "lockstep" if parse_link(hil).is_socket else "realtime"
        except HilError:
            return "realtime"  # the error is named where the options are checked
    return "lockstep"


def node_commands(sc_path: Path, opts: RunOptions, plant_port: int, fsw_port: int,
                  mcap: Path, meta: dict[str, str],
                  zenoh_configs: dict[str, Path] | None = None) -> dict[str, list[str]]:
    """The three command lines, as lists for subprocess. ``python -m`` of the same
    interpreter, so the run never depends on what is on PATH. With ``zenoh_configs`` (node ->
    its secured Zenoh configuration) the links are TLS."""
    py = [sys.executable, "-m"]
    common = ["--scenario", str(sc_path), "--mode", opts.mode]
    if opts.imu_rate:
        common += ["--imu-rate", str(opts.imu_rate)]
    proto = "tls" if zenoh_configs else "tcp"
    plant_ep, fsw_ep = f"{proto}/127.0.0.1:{plant_port}", f"{proto}/127.0.0.1:{fsw_port}"
    peers = [c.NODE_BRIDGE] if opts.hil else [c.NODE_FSW, c.NODE_BRIDGE]
    plant = py + ["plant_server.node", *common, "--listen", plant_ep]
    for peer in peers:
        plant += ["--wait-for", peer]
    if opts.until:
        plant += ["--until", opts.until]
    if opts.max_time:
        plant += ["--max-time", repr(opts.max_time)]
    for f in opts.faults:
        plant += ["--fault", f]
    fsw = py + ["flightsw.node", *common, "--listen", fsw_ep, "--connect", plant_ep,
                "--wait-for", c.NODE_BRIDGE]
    if opts.controller:
        fsw += ["--controller", opts.controller]
    fsw += ["--anti-windup", opts.anti_windup]
    if opts.fin_deg is not None:
        fsw += ["--fin-deg", repr(opts.fin_deg)]
    if opts.step_at is not None:
        fsw += ["--step-at", repr(opts.step_at)]
    bridge = py + ["bridge.node", "--out", str(mcap), "--connect", plant_ep,
                   "--scenario", str(sc_path)]
    if opts.hil:  # the loop's traffic goes through the bridge: it must not wait its turn
        bridge += ["--nice", "0"]
    if not opts.hil:
        bridge += ["--connect", fsw_ep]
    for k, v in meta.items():
        bridge += ["--meta", f"{k}={v}"]
    if opts.mavlink_out:
        bridge += ["--mavlink-out", opts.mavlink_out]
    if opts.signing_key:
        bridge += ["--signing-key", str(Path(opts.signing_key).resolve())]
    if opts.foxglove is not None:
        bridge += ["--foxglove", str(opts.foxglove), "--foxglove-host", opts.foxglove_host]
    if opts.hil:  # no flightsw; the flight computer on the line may take a while to come
        bridge += ["--hil", opts.hil, "--expect", c.NODE_PLANT, "--startup-timeout",
                   str(HIL_STARTUP_S)]
        # the bridge announces itself only once the flight computer is there: the plant
        # must wait as long as the bridge does, and a little longer
        plant += ["--startup-timeout", str(HIL_STARTUP_S + 10)]
        if opts.hil_heartbeat_timeout is not None:
            bridge += ["--hil-heartbeat-timeout", repr(opts.hil_heartbeat_timeout)]
        cmds = {c.NODE_BRIDGE: bridge, c.NODE_PLANT: plant}
    else:
        cmds = {c.NODE_BRIDGE: bridge, c.NODE_FSW: fsw, c.NODE_PLANT: plant}
    for name, path in (zenoh_configs or {}).items():
        cmds[name] += ["--zenoh-config", str(path)]
    for name, flags in opts.extra.items():
        cmds[name] = cmds[name] + list(flags)
    return cmds


def _last_line(path: Path) -> str:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1].strip() if lines else ""


GRACE_S = 5.0
CONSEQUENCE = "went away"  # how a node says it stopped because a peer of its flight left


def _failed(procs: dict[str, subprocess.Popen]) -> dict[str, int]:
    """name -> exit code of the processes that have exited with an error."""
    return {name: p.returncode for name, p in procs.items() if p.poll() not in (None, 0)}


def _failure(codes: dict[str, int], logs: dict[str, Path]) -> str:
    """The one line that says why a run failed, from the processes that had failed when it
    was seen (name -> exit code). The cause comes first: a process killed by a signal, then
    one that failed on its own, before those that stopped because a peer went away (one
    polling round can see the dead process and the first of its peers to follow it)."""
    whys = {name: _last_line(logs[name]) or "no output" for name in codes}
    name = min(codes, key=lambda n: (codes[n] >= 0, CONSEQUENCE in whys[n]))
    code = codes[name]
    if code < 0:
        try:
            sig = signal.Signals(-code).name
        except ValueError:
            sig = f"signal {-code}"
        return f"{name} exited with code {code} (killed by {sig}): the flight was cut short"
    return f"{name} exited with code {code}: {whys[name]}"


def _wait_all(procs: dict[str, subprocess.Popen], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while any(p.poll() is None for p in procs.values()) and time.monotonic() < deadline:
        time.sleep(0.02)


def _stop(procs: dict[str, subprocess.Popen]) -> None:
    for p in procs.values():
        if p.poll() is None:
            p.terminate()
    deadline = time.monotonic() + GRACE_S
    for p in procs.values():
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run_processes(sc: scn.Scenario, opts: RunOptions, out: Path,
                  meta: dict[str, str]) -> dict[str, dict]:
    """Fly the three-process run (with ``--hil``: plant and bridge, and the ``--fsw-exec``
    flight computer); returns name -> {pid, exit_code}. Raises LaunchError with the cause
    when a process fails; the others are stopped and the log is still closed."""
    from bridge.tools import fsw_exec

    if opts.port is not None:
        ports = [opts.port, opts.port + 1]
        for p in ports:
            if not port_free(p):
                raise LaunchError(f"port {p} on 127.0.0.1 is already in use (choose another "
                                  f"--port, or leave it out to pick free ports)")
    else:
        ports = free_ports(2)
    mcap = out / "flight.mcap"
    secrets_dir = None
    configs = None
    if opts.secure:
        from bridge.wire import security

        hil = bool(opts.hil)
        try:
            if opts.secrets is not None:
                configs = security.flight_configs(opts.secrets, hil)
            else:
                secrets_dir = Path(tempfile.mkdtemp(prefix="arc-sitl-secrets-"))
                configs = security.make_secrets(secrets_dir, security.flight_nodes(hil),
                                                hil=hil)
        except security.SecretsError as exc:
            if secrets_dir is not None:
                shutil.rmtree(secrets_dir, ignore_errors=True)
            raise LaunchError(str(exc)) from None
    cmds = node_commands(sc.source, opts, ports[0], ports[1], mcap, meta, configs)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    limit = 60.0 + (sc.timing.max_time_s * (1.5 if opts.mode == "realtime" else 5.0))
    deadline = time.monotonic() + limit
    failure = None
    killed_at = None
    fsw: subprocess.Popen | None = None
    fsw_stopped = False
    try:
        for name, cmd in cmds.items():
            logs[name] = out / f"{name}.log"
            with open(logs[name], "wb") as fh:
                procs[name] = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT,
                                               env=env, stdin=subprocess.DEVNULL)
        if opts.fsw_exec:  # once the bridge's line is open, whoever listens
            url = fsw_exec.line_open(logs[c.NODE_BRIDGE], procs[c.NODE_BRIDGE])
            logs[FSW_EXEC] = out / f"{FSW_EXEC}.log"
            fsw = fsw_exec.start(fsw_exec.command(opts.fsw_exec, opts.hil, url),
                                 logs[FSW_EXEC], env)
        watched = dict(procs, **({FSW_EXEC: fsw} if fsw is not None else {}))
        while any(p.poll() is None for p in procs.values()):
            failed = _failed(watched)
            if failed:
                failure = _failure(failed, logs)
                killed_at = time.monotonic()
                break
            if time.monotonic() > deadline:
                failure = f"the flight did not finish within {limit:.0f} s"
                break
            time.sleep(0.02)
        if killed_at is not None and not failure.startswith(FSW_EXEC):
            # The others see the failed peer's liveliness token vanish and wind down in order
            # (the plant reports, the bridge records it and closes the log); give them the
            # chance before stopping them. The flight computer has no token to see: they are
            # stopped at once (the bridge still closes the log). The first to fail may be
            # only the first to notice another's failure (the bridge closes its session,
            # then says why and exits): the cause is named from all that failed.
            _wait_all(procs, GRACE_S)
            failure = _failure(_failed(watched), logs)
    finally:
        _stop(procs)
        stopped_at = time.monotonic()
        if fsw is not None:
            fsw_stopped = fsw_exec.stop(fsw)
        if secrets_dir is not None:
            shutil.rmtree(secrets_dir, ignore_errors=True)
    result = {name: {"pid": p.pid, "exit_code": p.returncode} for name, p in procs.items()}
    if killed_at is not None:  # how long the others took to stop, once one had failed
        failure += f" (the others stopped {stopped_at - killed_at:.1f} s later)"
    if fsw is not None:  # its code after the flight is not the flight's failure
        result[FSW_EXEC] = {"pid": fsw.pid, "exit_code": fsw.returncode,
                            "stopped": fsw_stopped}
    if failure is None:
        bad = {n: p.returncode for n, p in procs.items() if p.returncode != 0}
        if bad:
            failure = _failure(bad, logs)
    if failure:
        raise LaunchError(failure)
    return result


def run_metadata(sc: scn.Scenario, opts: RunOptions, controller: str) -> dict[str, str]:
    """The ``run`` metadata record of a flight's log: what replay needs to re-fly it."""
    mode = opts.mode + (" in-process" if opts.in_process else "") + (" hil" if opts.hil else "")
    meta = {"scenario": sc.name, "controller": controller, "mode": mode,
            "anti_windup": opts.anti_windup, "scenario_file": sc.source.name,
            "imu_rate_hz": str(sc.timing.imu_rate_hz),
            "fin_deg": "" if opts.fin_deg is None else repr(opts.fin_deg)}
    if opts.step_at is not None:  # only then, so the metadata of other runs stays as it was
        meta["step_at_s"] = repr(opts.step_at)
    if opts.hil:  # the flight computer's controller is its own business
        meta.update(controller="hil", hil=opts.hil)
        if opts.fsw_exec:
            meta["fsw_exec"] = opts.fsw_exec
    return meta


def run(opts: RunOptions) -> tuple[dict, Path]:
    """Fly one run as the options say; returns the summary and the output folder."""
    from bridge.tools import inprocess, summary
    from flightsw.core import controller_name, law_options, make_config

    if opts.signing_key:  # a configured key that cannot be read is an error, before any start
        from bridge.wire.signing import load_signing_key

        load_signing_key(opts.signing_key)
    faults = tuple(scn.parse_fault(f) for f in opts.faults)
    sc = scn.with_overrides(scn.load(opts.scenario, opts.sets), faults=faults,
                            until=opts.until, imu_rate_hz=opts.imu_rate,
                            max_time_s=opts.max_time)
    controller = opts.controller or controller_name(sc)
    # names a bad choice before anything starts
    make_config(sc, opts.controller,
                **law_options(opts.anti_windup, opts.fin_deg, opts.step_at))
    if opts.secrets is not None:
        opts = dataclasses.replace(opts, secure=True)
    if opts.in_process and opts.secure:
        raise LaunchError("--secure protects the Zenoh links between the processes; "
                          "--in-process has none")
    if opts.in_process and opts.mode != "lockstep":
        raise LaunchError("--in-process runs in lockstep only (there is no wall clock to pace)")
    if opts.foxglove is not None:
        if opts.in_process:
            raise LaunchError("--foxglove serves the flight from arc-bridge, and --in-process "
                              "has none: fly without --in-process to watch it live")
        if not 0 < opts.foxglove < 65536:
            raise LaunchError(f"--foxglove: {opts.foxglove} is not a port (1 to 65535)")
        if not port_free(opts.foxglove, opts.foxglove_host):
            raise LaunchError(f"--foxglove: cannot listen on {opts.foxglove_host} port "
                              f"{opts.foxglove}: it is in use (another live flight?) or the "
                              "host is not an address of this machine")
        print(f"arc-sitl: the flight is served live on ws://{opts.foxglove_host}:"
              f"{opts.foxglove} (in Foxglove: Open connection, Foxglove WebSocket)",
              file=sys.stderr, flush=True)
    if opts.fsw_exec and not opts.hil:
        raise LaunchError("--fsw-exec starts the flight computer of a --hil line: give the "
                          "line too, e.g. --hil udpin:127.0.0.1:0")
    if opts.hil:
        if opts.in_process:
            raise LaunchError("--hil flies plant-server and arc-bridge as processes, not "
                              "--in-process: the flight computer is on the line")
        from bridge.wire.hil_protocol import HilError, parse_link

        try:
            parse_link(opts.hil)
        except HilError as exc:
            raise LaunchError(f"--hil {exc}") from None
        if opts.fsw_exec:  # a command that cannot be run is named before anything starts
            from bridge.tools import fsw_exec

            fsw_exec.command(opts.fsw_exec, opts.hil)
        imu_period_ns = 1_000_000_000 // sc.timing.imu_rate_hz
        if imu_period_ns % 1000:  # HIL_SENSOR's time_usec would not name the sample
            raise LaunchError(f"--hil: [timing] imu_rate_hz = {sc.timing.imu_rate_hz} gives "
                              f"a period of {imu_period_ns} ns; HIL_SENSOR stamps samples in "
                              "whole microseconds, so the period must be one (e.g. 100, 200, "
                              "250, 500 or 1000 Hz)")
    out = Path(opts.out) if opts.out else default_out_dir(sc.name)
    out.mkdir(parents=True, exist_ok=True)
    if opts.sets:  # every process, and the log, gets the scenario as overridden
        path, data = scn.read(opts.scenario)
        flown = scn.write(scn.apply_sets(data, opts.sets, path), path,
                          out / "scenario" / path.name)
        sc = dataclasses.replace(sc, source=flown)
    meta = run_metadata(sc, opts, controller)
    mcap = out / "flight.mcap"
    if opts.in_process:
        # the flight's messages as it wrote them: the summary and the plot need no read-back
        flight = inprocess.fly(sc, mcap, opts.controller, meta, anti_windup=opts.anti_windup,
                               fin_deg=opts.fin_deg, step_at_s=opts.step_at)
        processes = {"arc-sitl": {"pid": os.getpid(), "exit_code": 0}}
    else:
        processes = run_processes(sc, opts, out, meta)
        flight = summary.FlightLog(mcap)
    result = summary.summarize(flight, processes)
    import json

    (out / "summary.json").write_text(json.dumps(result, indent=2) + "\n")
    if opts.plot:
        from bridge.tools.plot import plot_flight

        plot_flight(flight, out / "flight.png")
    return result, out
