"""A simulated cell on this machine: the robot and camera agents as processes, for the demo, the
benchmark and the tests.

`start_sim_cell` writes the agents' TOMLs into a folder (only what differs from the packaged
defaults: the prefix, the world's free port, whatever the caller adds), starts
``celebi-agent robot --sim`` and ``celebi-agent camera --sim`` on free loopback ports (the
simulated world on a third) with their logs beside the TOMLs, and returns once both agents'
liveliness tokens are up — or at once with the log of an agent that died starting. `SimCell.close`
stops them with SIGINT and returns their exit codes (0: a clean shutdown); they also stop by
themselves when the process that started them ends (``--exit-with-parent``), killed or not.

A secure cell (``secure``: a folder made by `agents.transport.security`, its credentials and one
Zenoh json5 per identity) runs the agents on their ``tls/localhost`` endpoints with mutual TLS
and access control; the cell's own client then speaks as its ``coordinator``.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from agents.transport.client import CelebiClient
from agents.transport.errors import AgentMissingError
from agents.transport.zenoh_config import ZenohSettings

KINDS = ("robot", "camera")
START_TIMEOUT_S = 600.0  # a fresh machine compiles the world's kernels first (minutes when loaded)


def free_ports(n: int) -> list[int]:
    """``n`` distinct free loopback ports (all bound at once, so none is handed out twice)."""
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_port() -> int:
    return free_ports(1)[0]


def write_agent_configs(
    folder: Path, prefix: str, world_port: int, robot_extra: str = "", camera_extra: str = "",
    sim_extra: str = "",
) -> dict[str, Path]:
    """``robot.toml``, ``camera.toml`` and ``sim.toml`` in ``folder`` (``*_extra``: more TOML lines of
    each; the simulated hardware's file is laid over `sim_mocks`' packaged default)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = {k: folder / f"{k}.toml" for k in ("sim", *KINDS)}
    paths["sim"].write_text(f'[world]\naddress = "127.0.0.1:{world_port}"\n{sim_extra}\n')
    for kind, extra in zip(KINDS, (robot_extra, camera_extra), strict=True):
        paths[kind].write_text(f'prefix = "{prefix}"\nsim_config = "sim.toml"\n{extra}\n')
    return paths


@dataclass
class SimCell:
    """Two agent processes under ``prefix``; ``endpoints``: kind → the Zenoh endpoint it listens on."""

    prefix: str
    endpoints: dict[str, str]
    procs: dict[str, subprocess.Popen]
    folder: Path
    client_config: Path | None = None  # a secure cell's coordinator json5

    @property
    def settings(self) -> ZenohSettings:
        if self.client_config is not None:
            return ZenohSettings(config_file=self.client_config)
        return ZenohSettings(connect=tuple(self.endpoints[k] for k in KINDS))

    def client(self) -> CelebiClient:
        return CelebiClient(self.settings, self.prefix)

    def cli_args(self) -> list[str]:
        """The flags a `celebi-agent` client command needs to reach this cell."""
        return ["--prefix", self.prefix, *(a for k in KINDS for a in ("-e", self.endpoints[k]))]

    def log(self, kind: str) -> Path:
        return self.folder / f"{kind}.log"

    def stop(self, kind: str, timeout_s: float = 30.0) -> int:
        """SIGINT, then the exit status (killed after ``timeout_s``)."""
        proc = self.procs[kind]
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return proc.returncode

    def close(self) -> dict[str, int]:
        return {k: self.stop(k) for k in KINDS}

    def __enter__(self) -> SimCell:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def wait_until_up(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Both agents' liveliness tokens; an agent process that exits meanwhile fails at once (its log)."""
        deadline = time.monotonic() + timeout_s
        with self.client() as c:
            while True:
                dead = {k: p.returncode for k, p in self.procs.items() if p.poll() is not None}
                if dead:
                    logs = "".join(f"\n--- {k}.log:\n{self.log(k).read_text()[-3000:]}" for k in dead)
                    raise AgentMissingError(f"agent processes exited while starting: {dead}{logs}")
                try:
                    c.wait_for(KINDS, timeout_s=2.0)
                    return
                except AgentMissingError:
                    if time.monotonic() > deadline:
                        raise


def start_agent(kind: str, config: Path, endpoint: str, log: Path, zenoh_config: Path | None = None,
                ) -> subprocess.Popen:
    """``celebi-agent <kind> --sim`` listening on ``endpoint`` (with ``zenoh_config``: that file's
    endpoints, TLS and access control), its output into ``log``."""
    zenoh = ["--listen", endpoint] if zenoh_config is None else ["--zenoh-config", str(zenoh_config)]
    with open(log, "w") as f:
        return subprocess.Popen(
            [sys.executable, "-m", "agents.cli", kind, "--sim", "--config", str(config), *zenoh,
             "--verbose", "--exit-with-parent"],
            stdout=f,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )


def start_sim_cell(
    folder: Path,
    prefix: str,
    robot_extra: str = "",
    camera_extra: str = "",
    sim_extra: str = "",
    timeout_s: float = START_TIMEOUT_S,
    secure: Path | None = None,
    clients: tuple[str, ...] = ("coordinator",),
    observers: tuple[str, ...] = (),
) -> SimCell:
    """The agents of a simulated cell under ``prefix``, up (see the module docstring); with
    ``secure`` (a folder) a secure cell whose credentials and configurations for the agents,
    ``clients`` and ``observers`` are written there."""
    world, *agents = free_ports(1 + len(KINDS))  # distinct: a world and an agent on one port broke a cell
    paths = write_agent_configs(Path(folder), prefix, world, robot_extra, camera_extra, sim_extra)
    zenoh: dict[str, Path | None] = dict.fromkeys(KINDS)
    client_config = None
    if secure is None:
        endpoints = {k: f"tcp/127.0.0.1:{port}" for k, port in zip(KINDS, agents, strict=True)}
    else:
        from agents.transport.security import cell_configs, generate_credentials

        endpoints = {k: f"tls/localhost:{port}" for k, port in zip(KINDS, agents, strict=True)}
        generate_credentials(Path(secure) / "credentials", clients, observers)
        configs = cell_configs(Path(secure) / "credentials", Path(secure), prefix, endpoints["robot"],
                               endpoints["camera"], clients, observers)
        zenoh = {k: configs[f"{k}-agent"] for k in KINDS}
        client_config = configs[clients[0]]
    procs = {k: start_agent(k, paths[k], endpoints[k], Path(folder) / f"{k}.log", zenoh[k]) for k in KINDS}
    cell = SimCell(prefix, endpoints, procs, Path(folder), client_config)
    try:
        cell.wait_until_up(timeout_s)
    except BaseException:
        cell.close()
        raise
    return cell
