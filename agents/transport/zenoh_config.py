"""Zenoh session configuration: Zenoh's own json5 file and/or a few flags, over a loopback default.

The embedded default needs nothing installed and no router: peer mode, multicast and gossip
scouting off, every endpoint on 127.0.0.1, a 5 s link lease (a frozen peer is dropped after 5 s,
not Zenoh's default 10 s; a killed one at once). Each agent listens on its own port (robot 7447,
camera 7448) and a client connects to both, so the graph is explicit and starts in
milliseconds (multicast discovery can take seconds and is broken in many containers). A lab
passes its own file (``--zenoh-config lab.json5``: routers, TLS, access control, …) and/or
overrides the mode, endpoints and lease with flags; flags win over the file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh

from celebi.errors import ConfigError

ROBOT_ENDPOINT = "tcp/127.0.0.1:7447"
CAMERA_ENDPOINT = "tcp/127.0.0.1:7448"
# How long a peer may stay silent before its link (and its liveliness tokens) is dropped; a process
# announces its own, and each end of a link expires the other by the other's. Zenoh's default is
# 10 s; a robot should stop sooner when the client of its motion freezes or its network goes. 2 s
# was too short: on a loaded 2-core machine (load >= 9) normal-priority processes stall for up to
# ~2 s, and a client that stalls longer than the AGENT's lease drops the link itself when it runs
# again (measured: agent 2 s / client 6 s, client frozen 3 s: the client closes the link on
# resuming), so one lease serves every role. 5 s is 2.5x the worst stall measured there.
LEASE_MS = 5000
LEASE_RANGE_MS = (500, 60_000)
Mode = Literal["peer", "client", "router"]


@dataclass(frozen=True)
class ZenohSettings:
    """What a Celebi process needs to open its Zenoh session.

    ``config_file``: a Zenoh json5 configuration (None: the embedded loopback default).
    ``mode``, ``listen``, ``connect``, ``lease_ms``: override the file's (None: keep the file's /
    default's). Every process of a cell should use the same lease (see ``LEASE_MS``).
    """

    config_file: Path | None = None
    mode: Mode | None = None
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] | None = None
    lease_ms: int | None = None
    extra: dict[str, object] = field(default_factory=dict)  # json5 key path → value

    def __post_init__(self) -> None:
        lo, hi = LEASE_RANGE_MS
        if self.lease_ms is not None and not (isinstance(self.lease_ms, int) and lo <= self.lease_ms <= hi):
            raise ConfigError(
                f"Zenoh lease (--lease-ms, lease_ms) must be an integer in [{lo}, {hi}] ms, "
                f"got {self.lease_ms!r}"
            )

    def build(self) -> zenoh.Config:
        """The `zenoh.Config`; a bad file or key raises `ConfigError` naming it."""
        if self.config_file is not None:
            path = Path(self.config_file)
            if not path.is_file():
                raise ConfigError(f"Zenoh config file not found: {path}")
            try:
                conf = zenoh.Config.from_file(str(path))
            except zenoh.ZError as e:
                raise ConfigError(f"Zenoh config file {path} is invalid: {e}") from None
        else:
            conf = zenoh.Config()
            _insert(conf, "scouting/multicast/enabled", False)
            _insert(conf, "scouting/gossip/enabled", False)
            _insert(conf, "mode", "peer")
            _insert(conf, "listen/endpoints", [])
            _insert(conf, "connect/endpoints", [])
            _insert(conf, "transport/link/tx/lease", LEASE_MS)
        if self.mode is not None:
            _insert(conf, "mode", self.mode)
        if self.listen is not None:
            _insert(conf, "listen/endpoints", list(self.listen))
        if self.connect is not None:
            _insert(conf, "connect/endpoints", list(self.connect))
        if self.lease_ms is not None:
            _insert(conf, "transport/link/tx/lease", self.lease_ms)
        for key, value in self.extra.items():
            _insert(conf, key, value)
        return conf

    def with_defaults(self, listen: tuple[str, ...] = (), connect: tuple[str, ...] = ()) -> ZenohSettings:
        """These settings with a role's default endpoints where neither a file nor a flag set them."""
        if self.config_file is not None:
            return self
        return ZenohSettings(
            None,
            self.mode,
            self.listen if self.listen is not None else listen,
            self.connect if self.connect is not None else connect,
            self.lease_ms,
            dict(self.extra),
        )


def _insert(conf: zenoh.Config, key: str, value) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except zenoh.ZError as e:
        raise ConfigError(f"Zenoh config key {key!r} = {value!r} is invalid: {e}") from None


_LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1", "[::1]")


def _listen_endpoints(conf: zenoh.Config) -> list[str]:
    """The endpoints a configuration listens on (Zenoh gives a list, or one list per mode)."""
    value = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(value, dict):
        mode = json.loads(conf.get_json("mode")) or "peer"
        value = value.get(mode, [])
    return [str(e) for e in value or []]


def _is_loopback(endpoint: str) -> bool:
    address = endpoint.split("/", 1)[-1].split("#", 1)[0]
    host = address.rsplit(":", 1)[0]
    return host in _LOOPBACK_HOSTS or host.startswith("127.")


def check_listen_is_secure(settings: ZenohSettings, who: str, insecure: bool = False) -> list[str]:
    """An agent listens off this machine only over TLS: a ``tcp/`` (or other plain) endpoint that is
    not loopback is a `ConfigError` — anyone on that network could command the agent — unless
    ``insecure``; returns the plain non-loopback endpoints it allowed."""
    plain = [e for e in _listen_endpoints(settings.build())
             if not e.startswith("tls/") and not _is_loopback(e)]
    if plain and not insecure:
        raise ConfigError(
            f"the {who} would listen on {', '.join(plain)} without TLS: anyone who reaches that network "
            "could command it. Use a secure cell's tls/ endpoints (`celebi-agent credentials generate`, "
            "docs/protocol.md \"A secure cell\"), listen on loopback, or pass --insecure to accept the risk"
        )
    return plain


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a session; close it (``with`` or ``close()``): zenoh-python hangs at exit otherwise."""
    conf = settings.build()
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        raise ConfigError(f"cannot open the Zenoh session: {e}") from None
