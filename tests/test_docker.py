"""Static checks of ``docker/``: no Docker engine is needed.

The compose services must run the nodes' own console scripts with flags their parsers accept,
wired as ``arc-sitl run --secure`` wires them (``bridge/tools/launcher.py``); only the hosts and
the secrets' folder differ. The one-shot ``secrets`` service must write what the nodes mount
(its command is run here for real). The image must install the project and may only point at
declared console scripts.
"""

from __future__ import annotations

import importlib
import json
import re
import shlex
import sys
import tomllib
from pathlib import Path, PurePosixPath

import pytest
import yaml

from bridge.tools import launcher
from bridge.wire import contract as c
from bridge.wire import security

from sitl_helpers import arc_sitl

ROOT = Path(__file__).resolve().parents[1]
DOCKER = ROOT / "docker"
COMPOSE = DOCKER / "compose.yaml"
DOCKERFILE = DOCKER / "Dockerfile"

NODES = (c.NODE_PLANT, c.NODE_FSW, c.NODE_BRIDGE)
SCHEDULER, WORKER, CAMPAIGN_RUN = "dask-scheduler", "dask-worker", "campaign"
CAMPAIGN = (SCHEDULER, WORKER, CAMPAIGN_RUN)  # the "campaign" profile
PLANT_PORT, FSW_PORT = 7447, 7448
LISTEN_HOST = "0.0.0.0"
SECRETS = "secrets"  # the service that makes a run's certificates and passwords
SECRETS_DIR = PurePosixPath("/secrets")  # where it writes them: SECRETS_DIR/<node>/


# --- helpers ---------------------------------------------------------------------------------


def load_pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def parse_node_args(module: str, argv: list[str]):
    """Parse argv with the node's own parser; fail (not exit) on a flag it does not know."""
    parser = importlib.import_module(module).build_parser()
    try:
        return parser.parse_args(argv)
    except SystemExit:
        pytest.fail(f"{module}.build_parser() rejects {argv}")


def flag_names(argv: list[str]) -> set[str]:
    return {a.split("=", 1)[0] for a in argv if a.startswith("--")}


def split_endpoint(endpoint: str) -> tuple[str, str, int]:
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    return proto, host, int(port)


def dockerfile_instructions(text: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) pairs, continuation lines joined, comments dropped."""
    out: list[tuple[str, str]] = []
    pending = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        line = pending + line
        pending = ""
        word, _, args = line.partition(" ")
        out.append((word.upper(), args.strip()))
    if pending:
        word, _, args = pending.strip().partition(" ")
        out.append((word.upper(), args.strip()))
    return out


def final_stage(instructions: list[tuple[str, str]]) -> list[tuple[str, str]]:
    starts = [i for i, (word, _) in enumerate(instructions) if word == "FROM"]
    assert starts, "the Dockerfile has no FROM"
    return instructions[starts[-1]:]


def exec_or_shell_words(args: str) -> list[str]:
    if args.startswith("["):
        return json.loads(args)
    return shlex.split(args)


def without_options(args: str) -> list[str]:
    """Words of a COPY/RUN/FROM line without its leading --options (--chown=..., --from=...)."""
    words = shlex.split(args)
    while words and words[0].startswith("--"):
        words.pop(0)
    return words


# --- fixtures --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


@pytest.fixture(scope="module")
def services(compose) -> dict:
    return compose["services"]


@pytest.fixture(scope="module")
def scripts() -> dict[str, str]:
    return load_pyproject()["project"]["scripts"]


@pytest.fixture(scope="module")
def commands(services) -> dict[str, list[str]]:
    cmds = {}
    for name in NODES:
        cmd = services[name]["command"]
        cmds[name] = shlex.split(cmd) if isinstance(cmd, str) else cmd
    return cmds


@pytest.fixture(scope="module")
def launch(tmp_path_factory):
    """What ``arc-sitl run`` (vanguard, lockstep) would hand the processes: the real
    ``launcher.run`` is stopped just before it starts them, so its metadata is the real one."""
    seen = {}

    class Captured(Exception):
        pass

    def capture(sc, opts, out, meta):
        seen.update(sc=sc, opts=opts, out=out, meta=meta)
        raise Captured

    opts = launcher.RunOptions(scenario="vanguard", mode="lockstep", secure=True,
                               out=tmp_path_factory.mktemp("run"), plot=False)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(launcher, "run_processes", capture)
        with pytest.raises(Captured):
            launcher.run(opts)
    configs = {n: SECRETS_DIR / n / security.CONFIG_FILE for n in NODES}
    cmds = launcher.node_commands(seen["sc"].source, seen["opts"], PLANT_PORT, FSW_PORT,
                                  seen["out"] / "flight.mcap", seen["meta"], configs)
    return {"cmds": cmds, "meta": seen["meta"], "sc": seen["sc"]}


@pytest.fixture(scope="module")
def launcher_modules(launch) -> dict[str, str]:
    """Node name -> the module the launcher runs with ``python -m``."""
    mods = {}
    for name, cmd in launch["cmds"].items():
        assert cmd[:2] == [sys.executable, "-m"], cmd
        mods[name] = cmd[2]
    return mods


@pytest.fixture(scope="module")
def compose_args(commands, launcher_modules) -> dict:
    """Parsed service commands. Unknown flags are left to the parser test, so one bad flag
    fails that test instead of every test that reads the wiring."""
    return {name: importlib.import_module(launcher_modules[name]).build_parser()
            .parse_known_args(commands[name][1:])[0] for name in NODES}


@pytest.fixture(scope="module")
def launcher_args(launch, launcher_modules) -> dict:
    return {name: parse_node_args(launcher_modules[name], launch["cmds"][name][3:])
            for name in NODES}


@pytest.fixture(scope="module")
def stage() -> list[tuple[str, str]]:
    return final_stage(dockerfile_instructions(DOCKERFILE.read_text()))


# --- compose: services and commands ----------------------------------------------------------


def test_compose_defines_the_three_node_services_and_their_secrets(services):
    # the default services (no profile) are the flight; the campaign profile's are below
    assert {n for n, svc in services.items() if not svc.get("profiles")} == {*NODES, SECRETS}
    assert {n for n, svc in services.items() if svc.get("profiles")} == set(CAMPAIGN)


@pytest.mark.parametrize("name", NODES)
def test_command_arguments_are_all_strings(commands, name):
    # An unquoted YAML value such as 7447 or "no" would not be a string.
    assert commands[name], f"{name} has an empty command"
    assert all(isinstance(a, str) for a in commands[name]), commands[name]


@pytest.mark.parametrize("name", NODES)
def test_service_runs_the_console_script_of_its_node(commands, scripts, launcher_modules, name):
    script = commands[name][0]
    assert script == name, f"service {name} runs {script}"
    assert script in scripts, f"{script} is not declared in [project.scripts]"
    module = scripts[script].partition(":")[0]
    assert module == launcher_modules[name], (
        f"{script} runs {module}, the launcher runs {launcher_modules[name]}")


@pytest.mark.parametrize("name", NODES)
def test_command_is_accepted_by_the_node_parser(commands, launcher_modules, name):
    args = parse_node_args(launcher_modules[name], commands[name][1:])
    assert args is not None


def test_node_parser_check_rejects_an_unknown_flag():
    with pytest.raises(pytest.fail.Exception):
        parse_node_args("plant_server.node", ["--no-such-flag"])


@pytest.mark.parametrize("name", NODES)
def test_service_passes_the_same_flags_as_the_launcher(commands, launch, name):
    assert flag_names(commands[name][1:]) == flag_names(launch["cmds"][name][3:])


@pytest.mark.parametrize("name", NODES)
def test_wait_for_and_mode_match_the_launcher(compose_args, launcher_args, name):
    ours, theirs = compose_args[name], launcher_args[name]
    assert sorted(ours.wait_for) == sorted(theirs.wait_for)
    assert getattr(ours, "mode", None) == getattr(theirs, "mode", None)


def test_plant_and_flight_software_fly_the_launcher_scenario(compose_args, launch):
    from bridge.wire import scenario as scn

    plant, fsw = compose_args[c.NODE_PLANT], compose_args[c.NODE_FSW]
    assert plant.scenario == fsw.scenario
    assert scn.load(plant.scenario).source == launch["sc"].source


def test_bridge_metadata_matches_what_the_launcher_records(compose_args, launch):
    meta = dict(kv.split("=", 1) for kv in compose_args[c.NODE_BRIDGE].meta)
    assert meta == launch["meta"]


# --- compose: wiring -------------------------------------------------------------------------


def test_endpoints_form_the_launcher_topology(compose_args):
    plant, fsw, bridge = (compose_args[n] for n in NODES)
    assert plant.listen == [f"tls/{LISTEN_HOST}:{PLANT_PORT}"]
    assert plant.connect == []
    assert fsw.listen == [f"tls/{LISTEN_HOST}:{FSW_PORT}"]
    assert fsw.connect == [f"tls/{c.NODE_PLANT}:{PLANT_PORT}"]
    assert bridge.listen == []
    assert sorted(bridge.connect) == sorted([f"tls/{c.NODE_PLANT}:{PLANT_PORT}",
                                             f"tls/{c.NODE_FSW}:{FSW_PORT}"])


@pytest.mark.parametrize("name", NODES)
def test_ports_and_protocols_are_the_launcher_ones(compose_args, launcher_args, name):
    def ports(endpoints):
        return sorted((proto, port) for proto, _, port in map(split_endpoint, endpoints))

    ours, theirs = compose_args[name], launcher_args[name]
    assert ports(ours.listen) == ports(theirs.listen)
    assert ports(ours.connect) == ports(theirs.connect)


@pytest.mark.parametrize("name", NODES)
def test_services_listen_on_all_interfaces(compose_args, name):
    for endpoint in compose_args[name].listen:
        assert split_endpoint(endpoint)[1] == LISTEN_HOST, endpoint


@pytest.mark.parametrize("name", NODES)
def test_connect_hosts_are_the_services_listening_on_those_ports(compose_args, name):
    listeners = {split_endpoint(ep)[2]: node
                 for node in NODES for ep in compose_args[node].listen}
    for endpoint in compose_args[name].connect:
        _, host, port = split_endpoint(endpoint)
        assert port in listeners, f"{name} connects to {endpoint}, where nothing listens"
        assert host == listeners[port], f"{name} connects to {endpoint}, {listeners[port]} " \
                                        f"listens on {port}"
        assert host != name, f"{name} connects to itself"


def test_peers_start_after_the_services_they_connect_to(compose_args, services):
    for name in NODES:
        hosts = {split_endpoint(ep)[1] for ep in compose_args[name].connect}
        depends = services[name].get("depends_on", [])
        assert hosts <= set(depends), f"{name} connects to {hosts}, depends on {depends}"


def test_services_share_a_network(services):
    nets = [set(services[n].get("networks", ["default"])) for n in NODES]
    assert set.intersection(*nets), nets


@pytest.mark.parametrize("name", NODES)
def test_services_do_not_restart_after_the_flight(services, name):
    assert services[name].get("restart") == "no"


def test_bridge_writes_its_log_into_a_mounted_volume(compose, compose_args):
    out = PurePosixPath(compose_args[c.NODE_BRIDGE].out)
    assert out.is_absolute(), out
    mounts = {}
    for vol in compose["services"][c.NODE_BRIDGE].get("volumes", []):
        if isinstance(vol, str):
            source, target = vol.split(":")[:2]
        else:
            source, target = vol.get("source"), vol["target"]
        mounts[PurePosixPath(target)] = source
    assert out.parent in mounts, f"{out} is not inside any of {list(mounts)}"
    source = mounts[out.parent]
    if not source.startswith((".", "/", "~")):  # a named volume must be declared
        assert source in (compose.get("volumes") or {}), f"volume {source} is not declared"


@pytest.mark.parametrize("name", NODES + CAMPAIGN)
def test_services_build_the_image_from_the_repository_root(services, name):
    build = services[name]["build"]
    assert (DOCKER / build["context"]).resolve() == ROOT
    assert (DOCKER / build["context"] / build["dockerfile"]).resolve() == DOCKERFILE


# --- compose: secrets ------------------------------------------------------------------------


def mounts_of(service: dict) -> dict[PurePosixPath, tuple[str, bool]]:
    """target -> (source, read-only) of a service's volumes, short or long syntax."""
    out = {}
    for vol in service.get("volumes", []):
        if isinstance(vol, str):
            source, target, *mode = vol.split(":")
            out[PurePosixPath(target)] = (source, "ro" in mode)
        else:
            out[PurePosixPath(vol["target"])] = (vol.get("source"), bool(vol.get("read_only")))
    return out


@pytest.fixture(scope="module")
def made_secrets(services, tmp_path_factory) -> Path:
    """The secrets service's own command, run here with its folder moved to a temporary one:
    what the nodes would find in their volumes."""
    cmd = services[SECRETS]["command"]
    assert cmd[:2] == ["arc-sitl", "secrets"], cmd
    assert PurePosixPath(cmd[2]) == SECRETS_DIR, cmd
    out = tmp_path_factory.mktemp("docker") / "secrets"
    r = arc_sitl("secrets", str(out), *cmd[3:])
    assert r.returncode == 0, r.stderr
    return out


def test_secrets_are_made_before_any_node_starts(services):
    assert services[SECRETS].get("network_mode") == "none"
    assert services[SECRETS]["image"] == services[c.NODE_PLANT]["image"]
    for name in NODES:
        depends = services[name].get("depends_on", {})
        assert isinstance(depends, dict), f"{name}: depends_on needs the long form"
        assert depends.get(SECRETS) == {"condition": "service_completed_successfully"}, name


@pytest.mark.parametrize("name", NODES)
def test_each_node_mounts_its_own_secrets_only_and_read_only(services, compose_args, name):
    ours = {t: m for t, m in mounts_of(services[name]).items() if t.is_relative_to(SECRETS_DIR)}
    assert list(ours) == [SECRETS_DIR / name], ours
    source, read_only = ours[SECRETS_DIR / name]
    assert read_only, f"{name} could change its own secrets"
    assert source in (yaml.safe_load(COMPOSE.read_text()).get("volumes") or {})
    assert mounts_of(services[SECRETS])[SECRETS_DIR / name] == (source, False)
    config = PurePosixPath(compose_args[name].zenoh_config)
    assert config == SECRETS_DIR / name / security.CONFIG_FILE


@pytest.mark.parametrize("name", NODES)
def test_the_secrets_command_writes_what_each_node_reads(made_secrets, compose_args, name):
    import zenoh

    rel = PurePosixPath(compose_args[name].zenoh_config).relative_to(SECRETS_DIR)
    path = made_secrets / rel
    assert path.is_file(), f"{path} is not written"
    zenoh.Config.from_file(str(path))  # Zenoh itself accepts it
    conf = json.loads(path.read_text())
    files = [v for v in conf["transport"]["link"]["tls"].values() if isinstance(v, str)]
    files.append(conf["transport"]["auth"]["usrpwd"]["dictionary_file"])
    for f in files:  # all in the node's own volume, so the container has them
        assert Path(f).is_relative_to(made_secrets / name), f
        assert Path(f).is_file(), f
    rules = {r["id"]: r["key_exprs"] for r in conf["access_control"]["rules"]}
    assert rules[f"publish-{name}"] == security.publishes(name)


def test_certificates_name_the_hosts_the_peers_connect_to(made_secrets, compose_args):
    from cryptography import x509

    for name in NODES:
        for endpoint in compose_args[name].connect:
            _, host, _ = split_endpoint(endpoint)
            pem = (made_secrets / host / security.CERT_FILE).read_bytes()
            san = x509.load_pem_x509_certificate(pem).extensions.get_extension_for_class(
                x509.SubjectAlternativeName).value
            assert host in san.get_values_for_type(x509.DNSName), (name, endpoint)


# --- Dockerfile ------------------------------------------------------------------------------


def test_dockerfile_base_image_is_python_3_11(stage):
    image = without_options(stage[0][1])[0]
    assert re.fullmatch(r"python:3\.11(\.\d+)?(-[\w.]+)?", image), image


def test_dockerfile_copies_the_project_and_pip_installs_it(stage):
    copied: dict[PurePosixPath, str] = {}  # path in the image -> repository path copied there
    workdir = PurePosixPath("/")
    target = None
    for word, args in stage:
        if word == "WORKDIR":
            workdir = workdir / args
        elif word in ("COPY", "ADD") and "--from" not in args:
            *sources, dest = without_options(args)
            for src in sources:
                src_path = PurePosixPath(src)
                into_dir = len(sources) > 1 or dest.endswith("/")
                if (ROOT / src).is_dir():  # a directory's contents land in dest
                    copied[workdir / dest] = str(src_path)
                else:
                    copied[workdir / dest / src_path.name if into_dir
                           else workdir / dest] = str(src_path)
        elif word == "RUN" and re.search(r"\bpip3? install\b", args):
            rest = re.split(r"\bpip3? install\b", args, maxsplit=1)[1]
            words = shlex.split(re.split(r"&&|;", rest)[0])
            positional = [w for w in words if not w.startswith("-")]
            assert positional, f"pip install with nothing to install: {args}"
            target = workdir / positional[0]
    assert target is not None, "no RUN pip install in the final stage"

    pyproject = load_pyproject()
    found = pyproject["tool"]["setuptools"]["packages"]["find"]["include"]
    packages = [p.rstrip("*") for p in found]
    readme = pyproject["project"].get("readme")
    readme = [readme] if isinstance(readme, str) else [readme["file"]] if readme else []
    for part in ["pyproject.toml", *readme, *packages]:
        assert (ROOT / part).exists(), part
        inside = copied.get(target) == "." or copied.get(target / part) == part
        assert inside, f"{part} is not copied to {target}, where pip installs from"


def test_dockerfile_runs_as_an_unprivileged_user(stage):
    users = [args.split(":")[0] for word, args in stage if word == "USER"]
    assert users, "no USER: the processes would run as root"
    user = users[-1]
    assert user not in ("root", "0")
    if not user.isdigit():
        runs = " ".join(args for word, args in stage if word == "RUN")
        assert re.search(rf"\b(useradd|adduser)\b[^&;]*\s{re.escape(user)}(\s|$)", runs), \
            f"user {user} is never created"


def test_dockerfile_prepares_the_log_folder_for_its_user(stage, compose_args):
    folder = str(PurePosixPath(compose_args[c.NODE_BRIDGE].out).parent)
    user = [args.split(":")[0] for word, args in stage if word == "USER"][-1]
    runs = " ".join(args for word, args in stage if word == "RUN")
    assert re.search(rf"\bmkdir\b[^&;]*\s{re.escape(folder)}(\s|$)", runs), \
        f"{folder} is not created"
    assert re.search(rf"\bchown\s+(-\S+\s+)*{re.escape(user)}(:\S+)?\s[^&;]*"
                     rf"{re.escape(folder)}(\s|$)", runs), f"{folder} is not given to {user}"


def test_dockerfile_prepares_the_secrets_mount_points_for_its_user(stage, services):
    user = [args.split(":")[0] for word, args in stage if word == "USER"][-1]
    runs = " ".join(args for word, args in stage if word == "RUN")
    for target in mounts_of(services[SECRETS]):
        assert re.search(rf"\bmkdir\b[^&;]*\s{re.escape(str(target))}(\s|$)", runs), \
            f"{target} is not created: a new volume there would be root's"
    assert re.search(rf"\bchown\s+(-\S+\s+)*{re.escape(user)}(:\S+)?\s[^&;]*"
                     rf"{re.escape(str(SECRETS_DIR))}(\s|$)", runs), \
        f"{SECRETS_DIR} is not given to {user}"


def test_dockerfile_default_command_is_a_declared_console_script(stage, scripts):
    entry = [exec_or_shell_words(a) for w, a in stage if w == "ENTRYPOINT"]
    cmd = [exec_or_shell_words(a) for w, a in stage if w == "CMD"]
    program = entry[-1] if entry else cmd[-1] if cmd else None
    if program is not None:
        assert program[0] in scripts, f"{program[0]} is not declared in [project.scripts]"


def effective_argv(stage: list[tuple[str, str]], service: dict) -> list[str]:
    """What a container of ``service`` runs: compose's ``command`` replaces the image's CMD
    only, and runs behind the ENTRYPOINT (the service's own, or else the image's)."""
    if "entrypoint" in service:
        entry = service["entrypoint"]
        entry = shlex.split(entry) if isinstance(entry, str) else list(entry or [])
    else:
        entries = [exec_or_shell_words(a) for w, a in stage if w == "ENTRYPOINT"]
        entry = entries[-1] if entries else []
    cmd = service["command"]
    return entry + (shlex.split(cmd) if isinstance(cmd, str) else list(cmd))


@pytest.mark.parametrize("name", NODES)
def test_each_container_runs_its_compose_command_as_written(stage, services, name):
    """Nothing runs in front of the node's console script: an ENTRYPOINT in the image would,
    unless the service replaced it."""
    argv = effective_argv(stage, services[name])
    cmd = services[name]["command"]
    assert argv == (shlex.split(cmd) if isinstance(cmd, str) else list(cmd))
    assert argv[0] == name


def test_an_image_entrypoint_would_run_in_front_of_the_compose_commands(services):
    stage = [("FROM", "python:3.11-slim"), ("ENTRYPOINT", '["tini", "--"]')]
    name = c.NODE_PLANT
    assert effective_argv(stage, services[name])[:2] == ["tini", "--"]
    assert effective_argv(stage, dict(services[name], entrypoint=[]))[0] == name


def test_dockerfile_gives_numba_a_cache_its_user_can_write(stage):
    # The plant's kernel is compiled with njit(cache=True): numba refuses to import it when it
    # finds no writable cache, and site-packages belongs to root.
    env = {}
    for word, args in stage:
        if word == "ENV":
            env.update(w.split("=", 1) for w in shlex.split(args) if "=" in w)
    assert "NUMBA_CACHE_DIR" in env, "NUMBA_CACHE_DIR is not set"
    assert PurePosixPath(env["NUMBA_CACHE_DIR"]).parts[:2] == ("/", "tmp"), env["NUMBA_CACHE_DIR"]


# --- the campaign profile: a Dask scheduler, workers, and a campaign flown on them -------------


def _words(services, name) -> list[str]:
    cmd = services[name]["command"]
    return shlex.split(cmd) if isinstance(cmd, str) else cmd


def _campaign_args(services):
    import argparse

    from bridge.tools.campaign import command

    words = _words(services, CAMPAIGN_RUN)
    assert words[:2] == ["arc-sitl", "campaign"], words
    parser = argparse.ArgumentParser()
    command.add_args(parser)
    try:
        return parser.parse_args(words[2:])
    except SystemExit:
        pytest.fail(f"arc-sitl campaign rejects {words[2:]}")


def _dask_args(words: list[str]) -> dict[str, str]:
    """--flag value pairs of a dask command (flags without a value map to "")."""
    out, i = {}, 0
    while i < len(words):
        if words[i].startswith("--"):
            has_value = i + 1 < len(words) and not words[i + 1].startswith("--")
            out[words[i]] = words[i + 1] if has_value else ""
            i += 2 if has_value else 1
        else:
            i += 1
    return out


@pytest.mark.parametrize("name", CAMPAIGN)
def test_campaign_services_are_in_the_campaign_profile_only(services, name):
    assert services[name]["profiles"] == ["campaign"]
    assert services[name].get("restart") == "no"
    assert all(isinstance(a, str) for a in _words(services, name)), _words(services, name)


def test_the_dask_command_comes_with_the_installed_dependencies():
    from importlib.metadata import entry_points

    assert entry_points(group="console_scripts", name="dask"), "no dask console script"
    deps = " ".join(load_pyproject()["project"]["dependencies"])
    assert "dask[distributed]" in deps and "pyarrow" in deps


def test_workers_connect_to_the_scheduler_and_fly_one_thread_each(services):
    sched = _words(services, SCHEDULER)
    assert sched[:2] == ["dask", "scheduler"]
    port = _dask_args(sched).get("--port", "8786")
    worker = _words(services, WORKER)
    assert worker[:2] == ["dask", "worker"]
    assert worker[2] == f"tcp://{SCHEDULER}:{port}"
    assert _dask_args(worker)["--nthreads"] == "1"  # the flight loop holds the GIL
    assert SCHEDULER in services[WORKER]["depends_on"]
    assert services[WORKER].get("deploy", {}).get("replicas", 1) >= 2


def test_the_campaign_flies_on_the_composed_cluster_into_a_volume(services, compose):
    from bridge.tools.campaign import spec

    args = _campaign_args(services)
    port = _dask_args(_words(services, SCHEDULER)).get("--port", "8786")
    assert args.scheduler == f"tcp://{SCHEDULER}:{port}"
    assert args.workers is None
    spec.resolve(args.campaign)  # built into the package the image installs
    assert args.resume, "a rerun of the profile must complete the campaign, not refuse it"
    out = PurePosixPath(str(args.out))
    mounts = [PurePosixPath(v.split(":")[1]) for v in services[CAMPAIGN_RUN]["volumes"]]
    assert any(m in out.parents for m in mounts), f"{out} is not inside any of {mounts}"
    assert set(services[CAMPAIGN_RUN]["depends_on"]) == {SCHEDULER, WORKER}


def test_the_campaign_services_share_a_network(services):
    nets = [set(services[n].get("networks", ["default"])) for n in CAMPAIGN]
    assert set.intersection(*nets), nets


def test_the_campaign_file_the_service_flies_is_package_data():
    found = load_pyproject()["tool"]["setuptools"]["package-data"]["bridge"]
    assert "campaigns/*.toml" in found
