"""A cell's identities and its secure Zenoh configurations: mutual TLS, and access control by identity.

On a lab network the embedded default (plain TCP on loopback, no access control) would let any
peer declare a client token and move the robot, or answer in an agent's place. A secure cell is
made of three things, all Zenoh's own mechanisms (docs/protocol.md, "A secure cell"):

- **Identities.** One certificate authority for the cell (`generate_credentials`) signs one key
  pair per process: ``robot-agent``, ``camera-agent``, the authorised clients (e.g.
  ``coordinator``: the loop, execute, calibration runs) and observers (recorders, viewers). The
  certificate's common name is the identity; private keys are written with mode 0600 and never
  leave the machine that generated them unless copied on purpose.
- **Mutual TLS** between every pair of processes (`transport/link/tls`, ``enable_mtls``): a peer
  without a certificate of the cell's authority cannot open a link at all.
- **Access control** (`access_control`, default deny) in every process's configuration
  (`cell_configs`): only authorised clients may query ``robot/execute``, ``robot/stop``,
  ``robot/reserve``, ``camera/capture`` and ``camera/reserve``; only the agents may publish the
  cell's streams, declare the agents' tokens and answer the agents' queryables — so a client drops
  a reply or a sample on ``robot/**`` that does not come from ``robot-agent``, and a forged answer
  is never read; observers may read streams and status, never command.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from pathlib import Path

from celebi.errors import ConfigError

AGENTS = ("robot-agent", "camera-agent")
CA_NAME = "celebi-cell-ca"
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
_SAYS = ["put", "delete", "reply", "liveliness_token", "declare_queryable"]  # what only an agent may send
_READ = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query", "reply",
         "liveliness_token"]


def _check_identity(name: str) -> str:
    if not name or not all(c.isalnum() or c in "-_" for c in name) or len(name) > 64:
        raise ConfigError(f"an identity must be 1-64 of A-Z a-z 0-9 - _, got {name!r}")
    return name


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def generate_credentials(out: str | Path, clients: tuple[str, ...] = ("coordinator",),
                         observers: tuple[str, ...] = (), hosts: tuple[str, ...] = DEFAULT_HOSTS,
                         days: int = 365) -> dict[str, Path]:
    """A certificate authority and one key pair per identity (the agents, ``clients``,
    ``observers``) in ``out``: ``ca.pem``, ``<identity>.pem``, ``<identity>.key`` (mode 0600).
    ``hosts``: the names and addresses the agents are reached by (each certificate's SAN: TLS checks
    the endpoint's host against it). Returns {name: path}."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    names = [*AGENTS, *(_check_identity(c) for c in clients), *(_check_identity(o) for o in observers)]
    if len(set(names)) != len(names):
        raise ConfigError(f"identities must be distinct, got {names}")
    if not 1 <= days <= 3650:
        raise ConfigError(f"days must lie in [1, 3650], got {days}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)
    valid = (now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days))

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(name(CA_NAME)).issuer_name(name(CA_NAME))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(valid[0]).not_valid_after(valid[1])
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False, encipher_only=False,
                                       decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    paths = {"ca": out / "ca.pem"}
    paths["ca"].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    sans: list[x509.GeneralName] = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    for identity in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(name(identity)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(valid[0]).not_valid_after(valid[1])
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        paths[identity] = out / f"{identity}.pem"
        paths[identity].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_private(out / f"{identity}.key", key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
    return paths


def _tls(creds: Path, identity: str) -> dict:
    key, cert = str(creds / f"{identity}.key"), str(creds / f"{identity}.pem")
    return {"root_ca_certificate": str(creds / "ca.pem"), "enable_mtls": True,
            "listen_private_key": key, "listen_certificate": cert,
            "connect_private_key": key, "connect_certificate": cert,
            "verify_name_on_connect": True}


def _rule(rule_id: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": key_exprs}


def access_control(identity: str, prefix: str, clients: tuple[str, ...], observers: tuple[str, ...]) -> dict:
    """The `access_control` section of ``identity``'s configuration (default deny)."""
    p = prefix
    subjects = [{"id": s, "cert_common_names": [s]} for s in (*AGENTS, *clients, *observers)]
    if identity in AGENTS:
        kind = identity.split("-")[0]
        own = [f"{p}/{kind}/**", f"{p}/agents/{kind}"]
        rules = [
            # what this agent says (streams, replies, its token) goes to every identity of the cell
            _rule("own-egress", ["egress"], _ALL_MESSAGES, own),
            # anyone of the cell may read it: subscribe, look up the agents, query status and frames
            _rule("read", ["ingress"], ["declare_subscriber", "declare_liveliness_subscriber",
                                        "liveliness_query"], [*own, f"{p}/agents/**"]),
            _rule("status", ["ingress"], ["query"], [f"{p}/{kind}/status", f"{p}/{kind}/tf_static",
                                                     f"{p}/{kind}/cell"]),
            # commands and the clients' tokens (the dead-man switch) only from authorised clients
            _rule("command", ["ingress"], ["query"],
                  [f"{p}/robot/execute", f"{p}/robot/stop", f"{p}/robot/reserve", f"{p}/camera/capture",
                   f"{p}/camera/image", f"{p}/camera/reserve"]),
            _rule("client-tokens", ["ingress"], ["liveliness_token", "reply"], [f"{p}/clients/**"]),
            _rule("watch-clients", ["egress"], ["declare_liveliness_subscriber", "liveliness_query"],
                  [f"{p}/clients/**"]),
        ]
        policies = [
            {"id": "everyone-reads", "rules": ["own-egress", "read", "status"],
             "subjects": [s["id"] for s in subjects]},
            {"id": "clients-command", "rules": ["command", "client-tokens", "watch-clients"],
             "subjects": list(clients)},
        ]
    else:
        commanding = identity in clients
        rules = [
            _rule("ask-robot", ["egress"], _READ, [f"{p}/robot/**", f"{p}/agents/**"]),
            _rule("ask-camera", ["egress"], _READ, [f"{p}/camera/**", f"{p}/agents/**"]),
            # what comes back from an agent is accepted only from that agent's identity
            _rule("robot-says", ["ingress"], _SAYS, [f"{p}/robot/**", f"{p}/agents/robot"]),
            _rule("camera-says", ["ingress"], _SAYS, [f"{p}/camera/**", f"{p}/agents/camera"]),
            _rule("own-token", ["egress"], ["liveliness_token", "reply"], [f"{p}/clients/**"]),
            _rule("token-lookups", ["ingress"], ["liveliness_query", "declare_liveliness_subscriber"],
                  [f"{p}/clients/**"]),
        ]
        policies = [
            {"id": "to-robot", "rules": ["ask-robot", "robot-says", "token-lookups"]
             + (["own-token"] if commanding else []), "subjects": ["robot-agent"]},
            {"id": "to-camera", "rules": ["ask-camera", "camera-says", "token-lookups"]
             + (["own-token"] if commanding else []), "subjects": ["camera-agent"]},
        ]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def cell_configs(creds: str | Path, out: str | Path, prefix: str, robot_endpoint: str, camera_endpoint: str,
                 clients: tuple[str, ...] = ("coordinator",), observers: tuple[str, ...] = (),
                 lease_ms: int = 5000) -> dict[str, Path]:
    """One Zenoh json5 per identity in ``out``: the agents listen on their ``tls/...`` endpoints,
    clients and observers connect to both; mutual TLS with ``creds`` (from `generate_credentials`)
    and each identity's access control. Returns {identity: path}."""
    creds, out = Path(creds).absolute(), Path(out)
    for e in (robot_endpoint, camera_endpoint):
        if not e.startswith("tls/"):
            raise ConfigError(f"a secure cell's endpoints must be tls/<host>:<port>, got {e!r}")
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    listen = {"robot-agent": [robot_endpoint], "camera-agent": [camera_endpoint]}
    for identity in (*AGENTS, *clients, *observers):
        if not (creds / f"{identity}.key").is_file():
            raise ConfigError(f"no key for {identity} in {creds} (generate the cell's credentials first)")
        conf = {
            "mode": "peer",
            "listen": {"endpoints": listen.get(identity, [])},
            "connect": {"endpoints": [] if identity in AGENTS else [robot_endpoint, camera_endpoint]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tls": _tls(creds, identity), "tx": {"lease": lease_ms}}},
            "access_control": access_control(identity, prefix, tuple(clients), tuple(observers)),
        }
        paths[identity] = out / f"{identity}.json5"
        paths[identity].write_text(json.dumps(conf, indent=2) + "\n")
    return paths
