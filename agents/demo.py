"""`celebi-agent demo`: the whole hardware-in-the-loop pipeline on simulated hardware, on one machine.

Starts a simulated robot agent and a simulated camera agent as separate processes (each on
its own free loopback port, the simulated world on a third: `agents.sim_cell`), waits for them
by liveliness, calibrates the cell as a lab would — the simulated cell's true camera mount and
container differ from the nominal ones (`sim_mocks` ``[truth]``), so hand-eye and then the
container frame are measured into ``<out>/calibrated-cell.toml`` (reports in
``<out>/calibrate-*``) and both agents are restarted on it — then runs the closed loop on that
cell and a small scene (one excavation round and one levelling round by default), and stops the
agents with SIGINT, checking that they shut down cleanly. Agent logs go to ``<out>/agents``.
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


# causal guidance, as the packaged loop: the excavation map on the loop's model (30 rollouts) is cached
# after the first demo, the levelling map (24, from the measured result) is made each time — both on the
# model's batch simulator (1,257 s for a demo with it cached: docs/benchmarks.md, "The demo")
DEMO_METHOD = "causal"


DEMO_HAND_EYE_VIEWS = 8  # the end-to-end calibration test's: within 2 mm / 0.5° of the truth
# a D435-like view (960 × 540, 77° wide; the packaged 160 × 120 leaves a ChArUco bit ~2 px wide) and the
# container's walls, for the calibration's images and the loop's captures alike
DEMO_CAMERA = ("[camera]\nwidth_px = 960\nheight_px = 540\nfx_px = 690.0\nfy_px = 690.0\n"
               "wall_thickness_m = 0.008\n")


def demo_loop_config(method: str | None = None, cell: str | None = None,
                     loop_config: Path | None = None) -> LoopConfig:
    """The demo's loop: the packaged loop TOML with ``method`` (default causal), 2 rollouts per
    excavation round and one levelling round of 1 — or the loop TOML ``loop_config`` (laid over the
    packaged one, as `celebi-agent loop --config` reads it; its own method unless ``method`` is given) —
    on ``cell``."""
    if loop_config is not None:
        config = load_loop_config(loop_config).replace(cell=cell)
        return config if method is None else config.replace(method=method)
    return load_loop_config().replace(
        method=method or DEMO_METHOD, excavate=PhaseConfig(iterations=2), level=PhaseConfig(iterations=1),
        level_rounds=1, cell=cell,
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
    method: str | None = None,
    calibrate: bool = True,
    loop_config: Path | None = None,
) -> Path:
    out = Path(out)
    prepare_out(out)
    agents_dir = out / "agents"
    t0 = time.perf_counter()
    echo(f"starting the simulated robot and camera agents (logs in {agents_dir})")
    cell = start_sim_cell(agents_dir, PREFIX, sim_extra=DEMO_CAMERA)
    cell_file = None
    try:
        if calibrate:
            cell_file = calibrate_cell(cell, out, echo)
            _check_codes(cell.close(), agents_dir)
            echo(f"restarting the agents on {cell_file}")
            line = f'cell = "{cell_file.resolve()}"'
            cell = start_sim_cell(out / "agents-calibrated", PREFIX, robot_extra=line, camera_extra=line,
                                  sim_extra=DEMO_CAMERA)
        loop = demo_loop_config(method, str(cell_file.resolve()) if cell_file else None, loop_config)
        report = run_loop(cell.settings, PREFIX, task, rounds, loop, out=out, wait_s=10.0, echo=echo)
    finally:
        codes = cell.close()
    _check_codes(codes, cell.folder)
    echo(f"demo finished in {time.perf_counter() - t0:.0f} s; agents stopped cleanly; report in {report}")
    return report


def calibrate_cell(cell, out: Path, echo: Callable[[str], None]) -> Path:
    """Hand-eye, then the container frame, of the running simulated cell into
    ``out/calibrated-cell.toml`` (each written only if its checks pass; a failed check raises)."""
    from agents.calibrate import CalibrationRun, run_container, run_hand_eye

    file = out / "calibrated-cell.toml"

    def run(kind: str) -> CalibrationRun:
        return CalibrationRun(cell.settings, PREFIX, "default", file, out / f"calibrate-{kind}", echo=echo)

    echo("calibrating the cell: its camera mount and container are not where the nominal cell says")
    run_hand_eye(run("hand-eye"), DEMO_HAND_EYE_VIEWS)
    run_container(run("container"))
    return file


def _check_codes(codes: dict[str, int], folder: Path) -> None:
    bad = {k: c for k, c in codes.items() if c != 0}
    if bad:
        raise AgentError(f"agents did not shut down cleanly: exit codes {bad} (see {folder})")
