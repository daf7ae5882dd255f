"""The identification study of docs/identification.md: known soil in a simulated world, fitted back.

A world simulator (one environment: its own sampling of the soil, the soil `WORLD` below) runs
`PUSHES` and records them as executions (`celebi.identify.synthetic`). The model — the same scene at
the world's resolution, started at the scene's own soil (φ 30°, every friction 0.5), its K
reconstructions of each start soil in one batch of environments (a simulator of its own; with K = 1
the world's, whose executions are recorded by then) — is fitted to the first execution alone and
to the first ``several`` together; the last push is held out. Reported: each
fit's values and errors against the world's, each parameter's half-width, and on the held-out push
the L1 of the model's prediction before the fit, after it, and with the world's true soil (the
floor: what the model's reconstruction and sampling leave when the soil is right).

``celebi identify study --out runs/identify-study --json docs/data/identification_study.json``
regenerates the committed numbers.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

from celebi.errors import ConfigError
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


def study_scene(data: dict | None = None):
    """The scene of ``data`` (a scene dict; default `STUDY_SCENE`)."""
    from celebi.sim import scene_from_dict

    return scene_from_dict(STUDY_SCENE if data is None else data)


def make_executions(world, grid, out: Path | None = None, pushes: Sequence[Push] = PUSHES) -> list[Execution]:
    """``pushes`` run in ``world`` (already holding the world's soil), saved under ``out`` if given."""
    executions = [simulate_execution(world, push, grid, name=f"push-{i}") for i, push in enumerate(pushes)]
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
              runtime: dict | None = None, progress: bool = False, scene: dict | None = None,
              pushes: Sequence[Push] = PUSHES) -> dict:
    """The study's numbers (module docstring) as a JSON-ready dict; the fits' results and the
    executions are written under ``out`` if given. ``scene`` (a scene dict, default `STUDY_SCENE`)
    and ``pushes`` (the last one held out) replace the study's own, e.g. for a smaller test."""
    from celebi.perception.grid import default_grid
    from celebi.sim import Simulator
    from celebi.tasks.rollout import default_batch_size

    if not 1 <= several <= len(pushes) - 1:
        raise ConfigError(f"several must lie in [1, {len(pushes) - 1}] (pushes but the held-out one), "
                          f"got {several}")
    t0 = time.perf_counter()
    scene_dict = STUDY_SCENE if scene is None else scene
    scene_ = study_scene(scene_dict)
    grid = default_grid(scene_.container.size[:2])
    runtime = runtime or {}
    world = Simulator(scene_, **runtime)
    model_start = current_values(world)
    apply_values(world, WORLD)
    truth = current_values(world)
    executions = make_executions(world, grid, out, pushes)
    fitted, held = executions[:-1], executions[-1]
    size = default_batch_size(config.samplings, world.n_particles)
    model = world if size == 1 else Simulator(scene_, n_envs=size, **runtime)
    try:
        fits = {label: _fit(model, scene_, chosen, config, model_start, truth, out, label, progress)
                for label, chosen in (("one", fitted[:1]), ("several", fitted[:several]))}
        names = config.parameters

        def held_out(values):
            return held_out_loss(model, held, {n: values[n] for n in names}, config.samplings, config.seed)

        held_out_m = {"execution": held.name, "before_fit_m": held_out(model_start),
                      "floor_true_soil_m": held_out(truth)}
        for label, fit in fits.items():
            held_out_m[f"after_fit_{label}_m"] = held_out(fit["values"])
    finally:
        if model is not world:
            model.close()
        world.close()
    return {"scene": scene_dict, "n_particles": world.n_particles, "model_envs": size,
            "world": {n: truth[n] for n in names}, "model_start": {n: model_start[n] for n in names},
            "pushes": [p.model_dump() for p in pushes], "config": config.model_dump(mode="json"),
            "fits": fits, "held_out": held_out_m, "runtime": runtime, "wall_s": time.perf_counter() - t0}


def _fit(model, scene, chosen: list[Execution], config: IdentifyConfig, model_start: dict, truth: dict,
         out: Path | None, label: str, progress: bool) -> dict:
    """One fit of the study from the model's start soil: its numbers; its result and figures saved
    under ``out`` (``fit-<label>.json``, ``fit-<label>-profiles.png``, ``fit-<label>-history.png``)."""
    from celebi.identify.plots import save_result_figures

    apply_values(model, model_start)
    result = Identification(chosen, scene, config, sim=model).run(progress=progress)
    if out is not None:
        result.save_json(out / f"fit-{label}.json")
        save_result_figures(result, out, f"fit-{label}-")
    return {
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
