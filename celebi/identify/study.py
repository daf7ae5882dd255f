"""The identification study of docs/identification.md: known soil in a simulated world, fitted back.

A world simulator (its own sampling of the soil, the soil `WORLD` below) runs `PUSHES` and records
them as executions (`celebi.identify.synthetic`). The model — the same scene at the world's
resolution, started at the scene's own soil (φ 30°, every friction 0.5) — is fitted to the first
execution alone and to the first ``several`` together; the last push is held out. Reported: each
fit's values and errors against the world's, each parameter's half-width, and on the held-out push
the L1 of the model's prediction before the fit, after it, and with the world's true soil (the
floor: what the model's reconstruction and sampling leave when the soil is right).

``celebi identify study --out runs/identify-study --json docs/data/identification_study.json``
regenerates the committed numbers.
"""

from __future__ import annotations

import time
from pathlib import Path

from celebi.identify.execution import Execution, save_execution
from celebi.identify.fit import Identification, IdentifyConfig
from celebi.identify.model import ExecutionModel
from celebi.identify.parameters import apply_values, current_values
from celebi.identify.synthetic import Push, simulate_execution

#: the study's scene: a 12 × 6 cm container with 3 cm of soil at 4 particles per 1 cm cell (~860)
STUDY_SCENE = {
    "container": {"size": [0.12, 0.06, 0.06]},
    "soil": {"box_min": [0.0, 0.0, 0.0], "box_max": [0.12, 0.06, 0.03], "particles_per_cell": 4, "seed": 7},
    "grid": {"dx": 0.01},
    "tool": {"blade_width": 0.03, "blade_length": 0.05, "thickness": 0.004, "wall_height": 0.01,
             "position": [0.02, 0.03, 0.05]},
}
#: the world's soil (the model starts at the scene's own: φ 30°, every friction 0.5)
WORLD = {"friction_angle_deg": 36.0, "tool_friction": 0.3, "wall_friction": 0.5, "floor_friction": 0.7}
#: the executions: the first ones are fitted, the last one is held out
PUSHES = (
    Push(x_start_m=0.02, y_m=0.03, depth_m=0.015, length_m=0.05),
    Push(x_start_m=0.015, y_m=0.03, depth_m=0.01, length_m=0.06, tilt_deg=20.0),
    Push(x_start_m=0.03, y_m=0.025, depth_m=0.02, length_m=0.04, tilt_deg=-15.0),
    Push(x_start_m=0.02, y_m=0.035, depth_m=0.012, length_m=0.055, tilt_deg=10.0),
)


def study_scene():
    from celebi.sim import scene_from_dict

    return scene_from_dict(STUDY_SCENE)


def make_executions(world, grid, out: Path | None = None) -> list[Execution]:
    """`PUSHES` run in ``world`` (already holding the world's soil), saved under ``out`` if given."""
    executions = [simulate_execution(world, push, grid, name=f"push-{i}") for i, push in enumerate(PUSHES)]
    if out is not None:
        for ex in executions:
            save_execution(out / f"{ex.name}.npz", ex)
    return executions


def held_out_loss(sim, execution: Execution, values: dict[str, float], samplings: int, seed: int) -> float:
    """The model's prediction L1 (m) of ``execution`` at soil ``values``, read on the mean of
    ``samplings`` reconstructions."""
    apply_values(sim, values)
    model = ExecutionModel(execution, sim.scene, sim.n_particles, samplings, seed)
    return model.evaluate(sim).loss


def run_study(config: IdentifyConfig, *, several: int = 3, out: Path | None = None,
              runtime: dict | None = None, progress: bool = False) -> dict:
    """The study's numbers (module docstring) as a JSON-ready dict; the fits' results and the
    executions are written under ``out`` if given."""
    from celebi.perception.grid import default_grid
    from celebi.sim import Simulator

    t0 = time.perf_counter()
    scene = study_scene()
    grid = default_grid(scene.container.size[:2])
    sim = Simulator(scene, **(runtime or {}))
    model_start = current_values(sim)
    apply_values(sim, WORLD)
    executions = make_executions(sim, grid, out)
    fitted, held = executions[:-1], executions[-1]
    truth = current_values(sim)
    fits = {}
    for label, chosen in (("one", fitted[:1]), ("several", fitted[:several])):
        apply_values(sim, model_start)
        fit = Identification(chosen, scene, config, sim=sim)
        result = fit.run(progress=progress)
        if out is not None:
            result.save_json(out / f"fit-{label}.json")
        fits[label] = {
            "executions": [e.name for e in chosen],
            "values": result.values,
            "errors": {n: result.values[n] - truth[n] for n in result.parameters},
            "half_widths": {n: r.half_width for n, r in result.reports.items()},
            "determined": {n: r.determined for n, r in result.reports.items()},
            "loss_start_m": result.loss_start_m, "loss_fit_m": result.loss_fit_m,
            "floor_m": result.floor_m, "loss_noise_m": result.loss_noise_m,
            "iterations": len(result.iterations), "best_iteration": result.best_iteration,
            "wall_s": result.wall_s,
        }
    names = config.parameters
    held_out = {"execution": held.name,
                "before_fit_m": held_out_loss(sim, held, {n: model_start[n] for n in names}, config.samplings,
                                              config.seed),
                "floor_true_soil_m": held_out_loss(sim, held, {n: truth[n] for n in names}, config.samplings,
                                                   config.seed)}
    for label, fit in fits.items():
        held_out[f"after_fit_{label}_m"] = held_out_loss(sim, held, fit["values"], config.samplings,
                                                         config.seed)
    sim.close()
    return {"scene": STUDY_SCENE, "n_particles": sim.n_particles, "world": {n: truth[n] for n in names},
            "model_start": {n: model_start[n] for n in names}, "pushes": [p.model_dump() for p in PUSHES],
            "config": config.model_dump(mode="json"), "fits": fits, "held_out": held_out,
            "runtime": runtime or {}, "wall_s": time.perf_counter() - t0}
