"""`celebi-agent demo`: the whole hardware-in-the-loop pipeline on simulated hardware, on one machine.

Starts a simulated robot agent and a simulated camera agent as separate processes (each on
its own free loopback port, the simulated world on a third: `agents.sim_cell`), waits for them
by liveliness, runs the closed loop on a small scene (one excavation round and one levelling
round by default), and stops them with SIGINT, checking that they shut down cleanly. Agent logs
go to ``<out>/agents``.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path

from agents.loop import LoopConfig, PhaseConfig, load_loop_config, run_loop
from agents.sim_cell import start_sim_cell
from agents.transport.errors import AgentError
from celebi.errors import ConfigError

PREFIX = "celebi/demo"


DEMO_METHOD = "rmsprop-0.1"  # the causal maps of the loop's model cost ~54 rollouts, ~15 min on 2 cores


def demo_loop_config(method: str = DEMO_METHOD) -> LoopConfig:
    return load_loop_config().replace(
        method=method, excavate=PhaseConfig(iterations=2), level=PhaseConfig(iterations=1), level_rounds=1
    )


MARKER = ".celebi-demo"  # marks a folder as a demo report, which the next demo may replace


def prepare_out(out: Path) -> None:
    """An empty report folder: a previous demo's is replaced, anything else is left alone (an error)."""
    if out.exists() and any(out.iterdir()):
        if not (out / MARKER).is_file():
            raise ConfigError(f"{out} exists and is not a demo report; choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by celebi-agent demo; the next demo replaces this folder\n")


def run_demo(
    out: Path,
    task: str = "excavate-1",
    rounds: int = 1,
    echo: Callable[[str], None] = print,
    method: str = DEMO_METHOD,
) -> Path:
    out = Path(out)
    prepare_out(out)
    agents_dir = out / "agents"
    t0 = time.perf_counter()
    echo(f"starting the simulated robot and camera agents (logs in {agents_dir})")
    cell = start_sim_cell(agents_dir, PREFIX)
    try:
        report = run_loop(
            cell.settings, PREFIX, task, rounds, demo_loop_config(method), out=out, wait_s=10.0, echo=echo
        )
    finally:
        codes = cell.close()
    bad = {k: c for k, c in codes.items() if c != 0}
    if bad:
        raise AgentError(f"agents did not shut down cleanly: exit codes {bad} (see {agents_dir})")
    echo(f"demo finished in {time.perf_counter() - t0:.0f} s; agents stopped cleanly; report in {report}")
    return report
