"""``arc-sitl run --secure``: real flights over TLS with passwords and an access-control list,
and real Zenoh peers that try to get in or to publish where they may not.

Every flight is a one-second lockstep flight of the default scenario, so each secured flight
must give the plain flight's commands bit for bit, whatever the hostile peers did."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest
import zenoh

from bridge.tools import launcher
from bridge.wire import contract as c
from bridge.wire import scenario as scn
from bridge.wire import security
from bridge.wire.ingress import Decoder
from bridge.wire.mavlink import Encoder, mavlink2
from bridge.wire.zenoh_link import session_config

from sitl_helpers import ROOT, arc_sitl, fin_commands, free_port_pair, read_messages

pytestmark = pytest.mark.integration

FLIGHT = ("--max-time", "1", "--no-plot")
ROGUE_SYSTEM_ID = 66  # MAVLink system id of the hostile peers' frames


def reports(mcap: Path) -> dict[str, dict]:
    """node -> the counters of its NodeReport in a log (the plant's and the flight
    software's, as there are)."""
    msgs = read_messages(mcap)
    return {node: json.loads(msgs[key][-1][1])["counters"]
            for node, key in ((c.NODE_PLANT, c.KEY_PLANT_REPORT),
                              (c.NODE_FSW, c.KEY_FSW_REPORT)) if key in msgs}


def truth(mcap: Path) -> list[bytes]:
    return [data for _, data in read_messages(mcap)[c.KEY_TRUTH]]


@pytest.fixture(scope="module")
def plain(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plain")
    r = arc_sitl("run", *FLIGHT, "--port", str(free_port_pair()), "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out / "flight.mcap"


@pytest.fixture(scope="module")
def secrets(tmp_path_factory) -> Path:
    """The run's secrets, made by the real command, so the tests can hand hostile peers
    pieces of them."""
    folder = tmp_path_factory.mktemp("secured") / "secrets"
    r = arc_sitl("secrets", str(folder))
    assert r.returncode == 0, r.stderr
    return folder


def node_config(secrets: Path, node: str) -> dict:
    return json.loads((secrets / node / security.CONFIG_FILE).read_text())


def start_secured(secrets: Path, port: int, out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "bridge.tools.cli", "run", *FLIGHT,
                             "--secrets", str(secrets), "--port", str(port), "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def open_peer(conf: dict, endpoints: list[str], tmp_path: Path,
              timeout_ms: int = 0) -> zenoh.Session:
    """A Zenoh session configured by ``conf`` that must reach every endpoint at once: a
    refused link raises ZError instead of being retried."""
    f = tmp_path / f"peer-{time.monotonic_ns()}.json5"
    f.write_text(json.dumps(conf))
    zc = session_config([], endpoints, f)
    zc.insert_json5("connect/timeout_ms", str(timeout_ms))
    zc.insert_json5("connect/exit_on_failure", "true")
    return zenoh.open(zc)


def wait_listening(port: int, flight: subprocess.Popen, timeout_s: float = 60.0) -> None:
    """Until the plant's listener accepts a TCP connection (it has come up)."""
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and flight.poll() is None:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.01)
    pytest.fail(f"the flight never listened on {port}: {flight.communicate()[1][-2000:]}")


def _outsiders(secrets: Path, tmp_path: Path) -> dict[str, tuple[dict, str]]:
    """Peers without the run's credentials: label -> (their Zenoh configuration, protocol)."""
    fsw = node_config(secrets, c.NODE_FSW)
    ca_only = {"transport": {"link": {"tls": {
        "root_ca_certificate": fsw["transport"]["link"]["tls"]["root_ca_certificate"]}}}}
    no_certificate = copy.deepcopy(ca_only)
    no_certificate["transport"]["auth"] = fsw["transport"]["auth"]
    no_password = copy.deepcopy(fsw)
    del no_password["transport"]["auth"]
    wrong_password = copy.deepcopy(fsw)
    wrong_password["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"
    other_run = security.make_secrets(tmp_path / "other-run")[c.NODE_FSW]
    return {"plain tcp": ({}, "tcp"),
            "the run's CA, no certificate, no password": (ca_only, "tls"),
            "flightsw's password, no certificate": (no_certificate, "tls"),
            "flightsw's certificate, no password": (no_password, "tls"),
            "flightsw's certificate, a wrong password": (wrong_password, "tls"),
            "another run's flightsw": (json.loads(other_run.read_text()), "tls")}


def test_peers_without_the_runs_credentials_cannot_join(secrets, plain, tmp_path):
    port = free_port_pair()
    out = tmp_path / "flight"
    flight = start_secured(secrets, port, out)
    outsiders = _outsiders(secrets, tmp_path)
    refused: dict[str, int] = dict.fromkeys(outsiders, 0)
    admitted: list[str] = []
    try:
        wait_listening(port, flight)
        # Knock on both listeners, again and again, for as long as the flight's processes
        # are up. A listener that is gone answers "connection refused": not counted.
        while flight.poll() is None:
            for label, (conf, proto) in outsiders.items():
                for p in (port, port + 1):
                    try:
                        open_peer(conf, [f"{proto}/127.0.0.1:{p}"], tmp_path).close()
                        admitted.append(f"{label} on {p}")
                    except zenoh.ZError as exc:
                        if "Connection refused" not in str(exc):
                            refused[label] += 1
        _, err = flight.communicate(timeout=120)
    finally:
        if flight.poll() is None:
            flight.kill()
    assert flight.returncode == 0, err
    assert not admitted
    assert all(refused.values()), refused  # each was turned away by a listener of the flight
    mcap = out / "flight.mcap"
    assert fin_commands(mcap) == fin_commands(plain)
    assert truth(mcap) == truth(plain)
    assert reports(mcap) == reports(plain)


class Intruder:
    """A peer admitted with a member's credentials that publishes under the other members'
    prefixes, never its own: fin commands (full deflection) and control records answering
    every sample it sees, and, as ``forges``: samples of its own (``arc/plant/``) or
    ground-station parameter sets (``arc/gcs/``)."""

    def __init__(self, session: zenoh.Session, sample_key: str, sample_type, limits,
                 forges: str):
        self.session, self.sample_key, self.type = session, sample_key, sample_type
        self.forges = forges
        self.encoder = Encoder(system_id=ROGUE_SYSTEM_ID)
        self.limits = limits
        self.samples_seen = 0
        self.sent = 0  # puts; to the flight's peers only (REMOTE), never to itself
        # a burst before the flight starts: a command for every control period to come
        for t_us in range(0, 1_000_001, 10_000):
            self._command(t_us)
        self.sub = session.declare_subscriber(sample_key, self._on_sample)

    def _command(self, t_us: int) -> None:
        frames = self.encoder.actuator_command(t_us, list(self.limits), self.limits)
        self._put(c.KEY_FSW_MAVLINK, frames, c.stamp(t_us * 1000, 0))
        self._put(c.KEY_FSW_CONTROL, b'{"seq": 0}', c.stamp(0, 0))

    def _put(self, key: str, payload: bytes, attachment: bytes) -> None:
        self.session.put(key, payload, attachment=attachment,
                         allowed_destination=zenoh.Locality.REMOTE)
        self.sent += 1

    def _on_sample(self, sample: zenoh.Sample) -> None:
        s = self.type.decode(sample.payload.to_bytes())
        self.samples_seen += 1
        self._command(s.t_ns // 1000)
        if self.forges == "samples":
            forged = msgspec.structs.replace(s, seq=s.seq + 1000)
            self._put(self.sample_key, forged.encode(), c.stamp(forged.t_ns, forged.seq))
        else:
            msg = mavlink2.MAVLink_param_set_message(1, 1, b"RR_KP", 999.0,
                                                     mavlink2.MAV_PARAM_TYPE_REAL32)
            self._put(c.KEY_GCS_MAVLINK, self.encoder.encode(msg), c.stamp(s.t_ns, 0))


def secured_commands(secrets: Path, port: int, out: Path) -> dict[str, list[str]]:
    """The command lines ``arc-sitl run --secrets`` starts for the one-second flight."""
    opts = launcher.RunOptions(max_time=1.0, secure=True, secrets=secrets)
    source = scn.load(opts.scenario).source
    return launcher.node_commands(source, opts, port, port + 1, out / "flight.mcap", {},
                                  security.flight_configs(secrets))


def test_a_members_identity_cannot_publish_outside_its_prefixes(secrets, plain, tmp_path):
    sc = scn.load("vanguard")
    sample_key, sample_type = c.topics(sc).sample_key, sc.vehicle_spec.sample
    limits = [a.limit for a in sc.vehicle_spec.actuators(sc)]
    port = free_port_pair()
    out = tmp_path / "flight"
    out.mkdir()
    cmds = secured_commands(secrets, port, out)
    procs: dict[str, subprocess.Popen] = {}
    intruders: dict[str, Intruder] = {}

    def start(node: str) -> None:
        with open(out / f"{node}.log", "wb") as log:
            procs[node] = subprocess.Popen(cmds[node], cwd=ROOT, stdout=log,
                                           stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    try:
        # The plant and the flight software first: the flight cannot start before the bridge
        # is up, so the intruders are in it, subscribed and their burst sent, before it does.
        start(c.NODE_PLANT)
        start(c.NODE_FSW)
        # The plant's identity may publish samples, the bridge's ground-station commands:
        # each forges what the other may.
        for node, forges in ((c.NODE_PLANT, "ground commands"), (c.NODE_BRIDGE, "samples")):
            session = open_peer(node_config(secrets, node),
                                [f"tls/127.0.0.1:{port}", f"tls/127.0.0.1:{port + 1}"],
                                tmp_path, timeout_ms=60_000)
            assert len(list(session.info.peers_zid())) == 2, f"{node}'s identity not admitted"
            intruders[node] = Intruder(session, sample_key, sample_type, limits, forges)
        start(c.NODE_BRIDGE)
        for p in procs.values():
            p.wait(timeout=120)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        for i in intruders.values():
            i.session.close()
    for node, p in procs.items():
        assert p.returncode == 0, (out / f"{node}.log").read_text()[-2000:]
    for node, i in intruders.items():  # they were in the flight while it flew
        assert i.samples_seen > 0, f"the intruder with {node}'s identity saw no sample"
    mcap = out / "flight.mcap"
    assert fin_commands(mcap) == fin_commands(plain)
    assert truth(mcap) == truth(plain)
    assert reports(mcap) == reports(plain)  # no stale, future or extra frame at the plant
    decoder = Decoder()
    logged = [m for _, data in read_messages(mcap)[c.KEY_FSW_MAVLINK]
              for m in decoder.feed(data)]
    assert logged and not [m for m in logged if m.get_srcSystem() == ROGUE_SYSTEM_ID]


def test_a_secured_hil_flight_lets_the_bridge_speak_for_the_flight_computer(tmp_path):
    from flightsw import c_law

    if c_law.compiler() is None:
        pytest.skip("no C compiler: set CC or install cc to build flightsw/c")
    c_law.build()
    r = arc_sitl("run", *FLIGHT, "--secure", "--hil", "udpin:127.0.0.1:0", "--fsw-exec",
                 f"{c_law.PROGRAM} {{url}}", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    plant = reports(tmp_path / "flight.mcap")[c.NODE_PLANT]
    assert plant["answers"] == 100 and plant["dropped_missing_answers"] == 0, plant
    assert not [f.name for f in tmp_path.rglob("*") if f.suffix in (".pem", ".json5")
                or f.name == security.USERS_FILE]  # the secrets stayed out of the run's folder


# --- the configuration, without flying -------------------------------------------------------


def test_the_nodes_settings_go_on_top_of_the_file(tmp_path):
    f = tmp_path / "zenoh.json5"
    f.write_text('{ mode: "client", scouting: { multicast: { enabled: true } },\n'
                 '  listen: { endpoints: ["tcp/0.0.0.0:7447"] },\n'
                 '  transport: { link: { tx: { lease: 4321 } } } }')
    conf = session_config(["tcp/127.0.0.1:9000"], [], f)
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 4321  # the file's
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:9000"]
    assert json.loads(session_config([], [], f).get_json("listen/endpoints")) == []


def test_a_bad_zenoh_config_is_named_and_the_node_stops(tmp_path):
    f = tmp_path / "broken.json5"
    f.write_text("{ transport: { link: { tlss: {} } } }")
    r = subprocess.run([sys.executable, "-m", "plant_server.node", "--zenoh-config", str(f),
                        "--listen", "tcp/127.0.0.1:0"], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 3
    assert f"--zenoh-config {f}" in r.stderr and "tlss" in r.stderr and ".rs:" not in r.stderr


def test_secrets_are_private_and_name_each_node(tmp_path):
    from cryptography import x509

    configs = security.make_secrets(tmp_path / "s", hosts=["sitl.example"])
    acls = set()
    for node, path in configs.items():
        d = path.parent
        for name in (security.KEY_FILE, security.USERS_FILE, security.CONFIG_FILE):
            assert (d / name).stat().st_mode & 0o077 == 0, f"{d / name} is readable by others"
        cert = x509.load_pem_x509_certificate((d / security.CERT_FILE).read_bytes())
        assert cert.subject.rfc4514_string() == f"CN={node}"
        names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert {node, "localhost", "sitl.example"} <= set(names.get_values_for_type(
            x509.DNSName))
        conf = json.loads(path.read_text())
        assert all(str(v).startswith(str(d)) for v in
                   conf["transport"]["link"]["tls"].values() if isinstance(v, str))
        acls.add(json.dumps(conf["access_control"], sort_keys=True))
    assert len(acls) == 1  # one policy for the whole flight
    users = (tmp_path / "s" / c.NODE_PLANT / security.USERS_FILE).read_text().split()
    assert sorted(u.split(":")[0] for u in users) == sorted(security.NODES)


def test_secrets_of_another_kind_of_flight_are_refused(tmp_path):
    security.make_secrets(tmp_path / "plain")
    security.flight_configs(tmp_path / "plain")
    with pytest.raises(security.SecretsError, match="--hil"):
        security.flight_configs(tmp_path / "plain", hil=True)
    with pytest.raises(security.SecretsError, match="arc-sitl secrets"):
        security.flight_configs(tmp_path / "nothing")


def test_secure_needs_processes():
    r = arc_sitl("run", "--secure", "--in-process", "--max-time", "0.1", "--no-plot")
    assert r.returncode == 1 and "--in-process has none" in r.stderr
