"""A secured flight: each node's Zenoh configuration for TLS, user/password authentication and
access control, made fresh for every run.

``make_secrets(folder)`` writes one sub-folder per node (``folder/<node>/``)::

    ca.pem        the run's certificate authority (its private key is never written)
    cert.pem      the node's certificate, signed by that authority, common name = node name
    key.pem       the node's private key (mode 0600)
    users.txt     user:password of every node of the flight, whom it admits (0600)
    zenoh.json5   the node's Zenoh configuration (0600: it holds the node's own password)

A node flies secured with ``--zenoh-config folder/<node>/zenoh.json5`` and ``tls/`` endpoints.
Zenoh does all the work (``transport/link/tls``, ``transport/auth/usrpwd``,
``access_control``); this module only writes its configuration:

- TLS on every link, mutual (``enable_mtls``): a peer needs a certificate of the run's
  authority to open a link at all, and the certificate's name must match the host it is
  reached at (``verify_name_on_connect``). Plain ``tcp/`` is refused
  (``transport/link/protocols``), and shared memory is off, so every byte between two nodes
  goes through TLS.
- user/password: a connecting peer must also prove one of the run's passwords to the
  listener (``users.txt``: the flight's members).
- access control, default deny: a node may put only under its own prefixes
  (``PUBLISHES``), declare only its own liveliness token, and subscribe and receive under
  ``arc/**``. The subjects are the peers' certificate common names: Zenoh knows the user name
  of a link only on its listening side (user/password authenticates the connecting peer
  alone), while both ends of a mutual-TLS link know the other's certificate, so only the
  common name names a peer on every link.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from collections.abc import Iterable
from pathlib import Path

from bridge.wire import contract as c

NODES = (c.NODE_PLANT, c.NODE_FSW, c.NODE_BRIDGE)
# What each node may put (its own prefixes; Zenoh key expressions). The bridge records; on
# Zenoh it publishes only the ground-station commands it accepted (arc/gcs/mavlink: it speaks
# for the ground station), its report and link events go straight into the log. In hardware
# in the loop it also speaks for the flight computer on the line (``hil=True``).
PUBLISHES = {
    c.NODE_PLANT: [f"{c.KEY_ROOT}/plant/**"],
    c.NODE_FSW: [f"{c.KEY_ROOT}/fsw/**"],
    c.NODE_BRIDGE: [f"{c.KEY_ROOT}/bridge/**", f"{c.KEY_ROOT}/gcs/**"],
}
HIL_PUBLISHES = {c.NODE_BRIDGE: [c.KEY_FSW_MAVLINK]}
VALID_DAYS = 30  # a run's certificates; `docker compose up` makes new ones every time
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "::1")

CA_FILE, CERT_FILE, KEY_FILE, USERS_FILE, CONFIG_FILE = (
    "ca.pem", "cert.pem", "key.pem", "users.txt", "zenoh.json5")


class SecretsError(RuntimeError):
    """The secrets of a run could not be written (folder not writable, bad host name)."""


def flight_nodes(hil: bool = False) -> list[str]:
    """The Zenoh nodes of a flight; in hardware in the loop the flight software is on the
    line, not on Zenoh."""
    return [n for n in NODES if not (hil and n == c.NODE_FSW)]


def publishes(node: str, hil: bool = False) -> list[str]:
    return PUBLISHES[node] + (HIL_PUBLISHES.get(node, []) if hil else [])


def access_control(nodes: Iterable[str] = NODES, hil: bool = False) -> dict:
    """Zenoh's ``access_control`` section of a flight (the same in every node's file)."""
    nodes = list(nodes)
    everyone = [f"subject-{n}" for n in nodes]
    rules = [
        {"id": "receive", "messages": ["put", "delete"], "flows": ["egress"],
         "permission": "allow", "key_exprs": [c.KEY_ALL]},
        {"id": "subscribe", "messages": ["declare_subscriber"], "flows": ["ingress", "egress"],
         "permission": "allow", "key_exprs": [c.KEY_ALL]},
        {"id": "watch-peers",
         "messages": ["declare_liveliness_subscriber", "liveliness_query"],
         "flows": ["ingress", "egress"], "permission": "allow",
         "key_exprs": [f"{c.KEY_ALIVE_PREFIX}/**"]},
        {"id": "forward-tokens", "messages": ["liveliness_token"], "flows": ["egress"],
         "permission": "allow", "key_exprs": [f"{c.KEY_ALIVE_PREFIX}/**"]},
    ]
    policies = [{"id": "members", "rules": [r["id"] for r in rules], "subjects": everyone}]
    for n in nodes:
        rules.append({"id": f"publish-{n}", "messages": ["put", "delete"], "flows": ["ingress"],
                      "permission": "allow", "key_exprs": publishes(n, hil)})
        rules.append({"id": f"token-{n}", "messages": ["liveliness_token"],
                      "flows": ["ingress"], "permission": "allow",
                      "key_exprs": [c.alive_key(n)]})
        policies.append({"id": f"own-{n}", "rules": [f"publish-{n}", f"token-{n}"],
                         "subjects": [f"subject-{n}"]})
    subjects = [{"id": f"subject-{n}", "cert_common_names": [n]} for n in nodes]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def zenoh_config(folder: Path, user: str, password: str, acl: dict) -> dict:
    """A node's Zenoh configuration (as a dict; JSON is JSON5) with its files in ``folder``."""
    f = {name: str((folder / name).resolve())
         for name in (CA_FILE, CERT_FILE, KEY_FILE, USERS_FILE)}
    tls = {"root_ca_certificate": f[CA_FILE], "enable_mtls": True,
           "listen_certificate": f[CERT_FILE], "listen_private_key": f[KEY_FILE],
           "connect_certificate": f[CERT_FILE], "connect_private_key": f[KEY_FILE],
           "verify_name_on_connect": True}
    return {
        "transport": {
            "link": {"protocols": ["tls"], "tls": tls},
            "auth": {"usrpwd": {"user": user, "password": password,
                                "dictionary_file": f[USERS_FILE]}},
            "shared_memory": {"enabled": False},
        },
        "access_control": acl,
    }


def flight_configs(folder: Path, hil: bool = False) -> dict[str, Path]:
    """The nodes' configuration files in a folder of ``make_secrets``, checked against the
    flight they are for (a folder made for another kind of flight would fail it midway)."""
    out = {}
    for n in flight_nodes(hil):
        path = Path(folder) / n / CONFIG_FILE
        try:
            conf = json.loads(path.read_text())
            rules = {r["id"]: r for r in conf["access_control"]["rules"]}
            granted = rules[f"publish-{n}"]["key_exprs"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise SecretsError(f"{path}: not a secured flight's configuration of {n} "
                               f"({exc}); make the folder with arc-sitl secrets") from None
        if sorted(granted) != sorted(publishes(n, hil)):
            kind = "with --hil" if hil else "without --hil"
            raise SecretsError(f"{path}: {n} may publish {granted}, a flight {kind} needs "
                               f"{publishes(n, hil)}: make the folder with arc-sitl secrets "
                               f"{'--hil ' if hil else ''}DIR")
        out[n] = path
    return out


# --- certificates ----------------------------------------------------------------------------


def _names(hosts: Iterable[str]):
    from cryptography import x509

    out = []
    for h in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            if not h or any(ch.isspace() for ch in h):
                raise SecretsError(f"bad host name {h!r}") from None
            out.append(x509.DNSName(h))
    return out


def _certificate(subject: str, issuer_name, issuer_key, public_key, ca: bool,
                 hosts: Iterable[str] = ()):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)])
    b = (x509.CertificateBuilder().subject_name(name).issuer_name(issuer_name or name)
         .public_key(public_key).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(minutes=5))
         .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None),
                        critical=True))
    if ca:
        b = b.add_extension(x509.KeyUsage(
            digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
            key_encipherment=False, data_encipherment=False, key_agreement=False,
            encipher_only=False, decipher_only=False), critical=True)
    else:
        b = (b.add_extension(x509.SubjectAlternativeName(_names(hosts)), critical=False)
             .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                   ExtendedKeyUsageOID.CLIENT_AUTH]),
                            critical=False))
    return b.sign(issuer_key, hashes.SHA256())


def _key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _pem(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _key_pem(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)  # the file may have existed with other bits


def make_secrets(folder: Path, nodes: Iterable[str] = NODES, hosts: Iterable[str] = (),
                 hil: bool = False) -> dict[str, Path]:
    """A new authority, and for each node its certificate (common name and a host name: the
    node's name, which is also its compose service, plus ``DEFAULT_HOSTS`` and ``hosts``),
    key, password and Zenoh configuration; node -> its configuration file."""
    nodes = list(nodes)
    folder = Path(folder)
    ca_key = _key()
    ca = _certificate(f"arc-sitl run authority {secrets.token_hex(4)}", None, ca_key,
                      ca_key.public_key(), ca=True)
    passwords = {n: secrets.token_urlsafe(24) for n in nodes}
    acl = access_control(nodes, hil)
    out = {}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        os.chmod(folder, 0o700)
        for n in nodes:
            d = folder / n
            d.mkdir(exist_ok=True)
            os.chmod(d, 0o700)
            key = _key()
            cert = _certificate(n, ca.subject, ca_key, key.public_key(), ca=False,
                                hosts=[n, *DEFAULT_HOSTS, *hosts])
            (d / CA_FILE).write_bytes(_pem(ca))
            (d / CERT_FILE).write_bytes(_pem(cert))
            _write_private(d / KEY_FILE, _key_pem(key))
            users = "".join(f"{m}:{passwords[m]}\n" for m in nodes)
            _write_private(d / USERS_FILE, users.encode())
            conf = zenoh_config(d, n, passwords[n], acl)
            _write_private(d / CONFIG_FILE, (json.dumps(conf, indent=2) + "\n").encode())
            out[n] = d / CONFIG_FILE
    except OSError as exc:
        raise SecretsError(f"cannot write the run's secrets to {folder}: {exc}") from None
    return out
