"""Key expressions of one cell, and the message type each carries.

Everything of a cell lives under a configurable prefix (default ``celebi/lab``); a lab with two
cells runs two prefixes on one Zenoh network. `KEYS` (read from ``agents/transport/keys.toml``) is the
single table docs/protocol.md and the recorder are built from: a key's suffix, what it is
(liveliness token, queryable, or published topic), its message type(s) and its description.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tomllib

from celebi.errors import ConfigError

DEFAULT_PREFIX = "celebi/lab"
Kind = Literal["liveliness", "queryable", "topic"]
_PREFIX_RE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


@dataclass(frozen=True)
class KeySpec:
    suffix: str
    kind: Kind
    msgtype: str = ""  # a topic's type; for a queryable its request type (none: an empty payload)
    reply_type: str = ""  # a queryable's reply type
    doc: str = ""


KEYS: dict[str, KeySpec] = {
    k["suffix"]: KeySpec(**k) for k in tomllib.loads(Path(__file__).with_suffix(".toml").read_text())["key"]
}


def check_prefix(prefix: str) -> str:
    if not _PREFIX_RE.match(prefix):
        raise ConfigError(
            f"cell prefix must be slash-separated words of letters, digits, '_' or '-' "
            f"(no wildcards, no leading or trailing '/'), got {prefix!r}"
        )
    return prefix


@dataclass(frozen=True)
class CellKeys:
    """The concrete key expressions under one prefix."""

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        check_prefix(self.prefix)

    def __call__(self, suffix: str) -> str:
        if suffix not in KEYS and not suffix.startswith("clients/"):
            raise KeyError(f"unknown key suffix {suffix!r}")
        return f"{self.prefix}/{suffix}"

    def client(self, client_id: str) -> str:
        return f"{self.prefix}/clients/{client_id}"

    @property
    def agents(self) -> str:
        return f"{self.prefix}/agents/*"

    @property
    def clients(self) -> str:
        return f"{self.prefix}/clients/*"

    @property
    def recorded(self) -> list[str]:
        """Every topic key, for a recorder."""
        return [self(s) for s, k in KEYS.items() if k.kind == "topic"]


def ros_topic(prefix: str, suffix: str) -> str:
    """The ROS 2 name a bridge maps a key to: ``celebi/lab/robot/tf`` → ``/celebi/lab/robot/tf``."""
    return f"/{prefix}/{suffix}"
