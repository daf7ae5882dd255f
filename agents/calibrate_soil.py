"""`celebi-agent calibrate soil`: the cell's soil identified from recorded executions, into its
calibration file.

The bags are those `celebi-agent execute --record` and the loop write; each completed skill
execution in them (`agents.recorded_executions`) is fitted at once (`celebi.identify.report
.fit_and_report`: the friction angle and the tool's, walls' and floor's Coulomb frictions by
default, on the model scene with the cell's soil so far as the start), with the loss profiles that
say how well the data determine each parameter. The file's ``[soil]`` (`celebi.cell.IdentifiedSoil`,
which the loop's model takes over its scene's) receives only what passed the checks:

- **the fit explains the data better**: the loss fell by more than its own sampling noise;
- **a parameter is determined**: its loss profile rises by the noise within a quarter of its range
  (`ParameterReport.determined`); an undetermined one is reported and left as it was.

Otherwise nothing is written and the command exits 1 naming the check.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from agents.calibrate import CalibrationRun
from calibration.cell_file import write_cell_tables
from calibration.errors import CalibrationError
from celebi.errors import ConfigError

#: a fit needs this many points per loss profile to say whether a parameter is determined
MIN_PROFILE_POINTS = 3


def run_soil(run: CalibrationRun, bags: Sequence[Path], config, task: str | None = None,
             before: np.ndarray | None = None, scene_path: Path | None = None,
             echo: Callable[[str], None] | None = None, runtime: dict | None = None):
    """Identify the soil from ``bags`` (`config`: a `celebi.identify.IdentifyConfig`) on the model
    scene ``scene_path`` (default: the task's, else the default scene), its simulator built with
    ``runtime`` (`Simulator`'s arch, precision, deterministic); the new cell."""
    from agents.recorded_executions import executions_from_bag
    from celebi.perception import default_grid
    from celebi.sim import load_scene
    from celebi.sim.config import with_cell_soil
    from celebi.tasks.task import Task

    echo = echo or run.echo
    if not bags:
        raise ConfigError("--bags must name at least one recording")
    cell = run.load()
    if task is not None:
        spec = Task.load(task)
        grid, scene = spec.grid, load_scene(scene_path or spec.scene_path())
    else:
        grid = default_grid(tuple(cell.container.size[:2]))
        scene = load_scene(scene_path) if scene_path is not None else load_scene()
    scene = with_cell_soil(scene, cell)  # start from what the cell knows
    executions = []
    for bag in bags:
        found = executions_from_bag(bag, grid, scene.time.dt, heights_before=before)
        echo(f"{bag}: {len(found)} execution(s)")
        executions += found
    return soil_into_cell(run, executions, scene, config, runtime=runtime, echo=echo,
                          about={"bags": [str(b) for b in bags]})


def soil_into_cell(run: CalibrationRun, executions: Sequence, scene, config, *, runtime: dict | None = None,
                   echo: Callable[[str], None] | None = None, about: dict | None = None):
    """Fit ``executions`` on ``scene`` (the report into ``run.report``), check the fit (module
    docstring) and write the determined parameters into ``run.file``; the new cell, or a
    `CalibrationError` naming the failed check with nothing written."""
    from celebi.identify.report import fit_and_report

    echo = echo or run.echo
    if config.profile_points < MIN_PROFILE_POINTS:
        raise ConfigError(f"--profile-points must be >= {MIN_PROFILE_POINTS}: the loss profiles decide which "
                          f"parameters are determined, got {config.profile_points}")
    result = fit_and_report(executions, scene, config, run.report, runtime=runtime, echo=echo)
    summary = {**(about or {}), "executions": [e.name for e in executions],
               "result": str(run.report / "result.json"), "values": result.values,
               "determined": {n: r.determined for n, r in result.reports.items()},
               "loss_start_m": result.loss_start_m, "loss_fit_m": result.loss_fit_m,
               "loss_noise_m": result.loss_noise_m, "floor_m": result.floor_m}
    try:
        gain = result.loss_start_m - result.loss_fit_m
        if not gain > result.loss_noise_m:
            raise CalibrationError(
                "fit improves", f"the loss fell by {gain * 1e3:.3f} mm, not more than its sampling noise "
                f"{result.loss_noise_m * 1e3:.3f} mm: the executions do not tell this soil from the cell's")
        determined = {n: result.values[n] for n, r in result.reports.items() if r.determined}
        if not determined:
            raise CalibrationError("parameter determined", "no parameter's loss profile rises by the loss's "
                                   "noise within a quarter of its range: record executions that move more "
                                   "soil (deeper, along a wall, down to the floor)")
    except CalibrationError as e:
        run.finish("soil", summary, e)
        raise
    kept = [n for n in result.parameters if n not in determined]
    residuals = {"loss_start_m": result.loss_start_m, "loss_fit_m": result.loss_fit_m,
                 "loss_noise_m": result.loss_noise_m}
    if result.floor_m is not None:
        residuals["floor_m"] = result.floor_m
    residuals.update({f"{n}_half_width": result.reports[n].half_width for n in determined})
    record = {"method": f"identify: Adam, {config.iterations} steps, K = {config.samplings}",
              "views": len(executions), "residuals": residuals}
    new = write_cell_tables(run.file, "soil", {"soil": determined}, record, base=run.base_tables())
    run.finish("soil", {**summary, "written": determined, "kept": kept})
    echo("soil: " + ", ".join(f"{n} {v:.4g}" for n, v in determined.items())
         + (f"; not determined, kept: {', '.join(kept)}" if kept else ""))
    echo(f"wrote {run.file} (report: {run.report})")
    return new
