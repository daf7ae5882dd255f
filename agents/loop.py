"""The closed loop: optimise Θ in the simulator, execute, measure, restart the model from the measurement.

Round k: the model's soil is rebuilt from the latest measured height map (before round 1, a
capture of the untouched soil); Θ is optimised on it by the comparison's own optimiser
(`celebi.optim`, driven as `celebi optimise` drives it — by default ``causal``, RMSprop on the
simulator's dL/dΘ with the causal guidance of a causal map estimated on the loop's model); the
model predicts the result with the ideal and with the planned timing; the robot executes the path
of Θ the model predicted (the task's own skill, sent as waypoints), moves out of the camera's
view, the camera measures,
and the loss, the features and each prediction's error against the measurement are recorded.
After the excavation rounds the loop levels: a levelling task whose start is the measured
excavation result and whose target is the flat surface at its mean height. The model and its
optimiser run in their own process (`agents.loop_model`): a Taichi compile or kernel in the
client's process would hold its GIL past Zenoh's link lease and cut the client off the agents.

Report folder: ``round-k/`` (measured and predicted height maps as .npy and PNG, ``round.json``,
the round's bag), ``loss.png`` (loss and prediction errors per round) and ``loop.json``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from contextlib import ExitStack, closing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field, field_validator

from agents.execute import Scoring, execute_measured, measure, report_dir, result_dict, sigterm_ends_cleanly
from agents.transport import messages as m
from agents.transport.client import CelebiClient
from agents.transport.recorder import Recorder, publish_own
from agents.transport.zenoh_config import ZenohSettings
from celebi.causal.ace import AceConfig
from celebi.config_io import ConfigModel, load_config
from celebi.errors import ConfigError
from celebi.perception.floor import format_floor
from celebi.tasks.task import GridSpec, Task, TaskSpec

DEFAULT_LOOP_CONFIG = Path(__file__).with_name("defaults") / "loop.toml"


class PhaseConfig(ConfigModel):
    iterations: Annotated[int, Field(ge=0, le=1000)] = 3  # model rollouts (with dL/dΘ) per round
    theta0: list[float] | None = None  # start Θ (default: zeros)


class ModelConfig(ConfigModel):
    """The optimiser's model: the task's scene with these overrides (e.g. a coarser sampling)."""

    arch: str = "cpu"
    precision: str = "f32"
    scene_overrides: dict[str, dict] = Field(default_factory=dict)
    # the predictions are the mean of this many samplings of the measured soil (the optimiser's
    # rollouts use the first): the prediction's floor falls as 1/√K (celebi.perception.floor)
    samplings: Annotated[int, Field(ge=1, le=64)] = 4


def _loop_ace() -> AceConfig:
    return AceConfig(betas=[-1.0, 0.0, 1.0], samples=2)


class LoopConfig(ConfigModel):
    method: str = "causal"  # one of the comparison's methods (celebi.optim.COMPARISON)
    # the causal map of each phase, estimated on the loop's model: 3 values × 2 soils per parameter
    # (30 rollouts for excavation, 24 for levelling; cached on disk by task, scene and settings)
    causal: AceConfig = Field(default_factory=_loop_ace)
    cma_sigma0: Annotated[float, Field(gt=0.0, le=2.0)] = 0.5
    excavate: PhaseConfig = PhaseConfig()
    level: PhaseConfig = PhaseConfig(iterations=2)
    level_rounds: Annotated[int, Field(ge=0, le=100)] = 1
    model: ModelConfig = ModelConfig()
    record: bool = True
    hardware_config: str | None = None  # the robot agent's hw settings and cell (default: packaged)


    @field_validator("method")
    @classmethod
    def _known_method(cls, name: str) -> str:
        from celebi.optim import COMPARISON

        if name not in COMPARISON:
            raise ValueError(f"must be one of {', '.join(COMPARISON)}, got {name!r}")
        return name


def load_loop_config(path: str | Path | None = None) -> LoopConfig:
    return load_config(LoopConfig, path if path is not None else DEFAULT_LOOP_CONFIG, "loop config")


@dataclass
class RoundRecord:
    phase: str
    index: int
    theta: list[float]
    optimised_losses: list[float]
    measured_loss: float
    predicted_loss_ideal: float
    predicted_loss_planned: float
    prediction_error_ideal_m: float
    prediction_error_planned_m: float
    prediction_floor_ideal_m: float | None
    prediction_floor_planned_m: float | None
    measured_features: dict
    target_features: dict
    execution: dict
    bag: str | None
    method: str
    guidance: list[str]  # the causal guidance's last decision per parameter (causal method)


def level_task_from(measured: np.ndarray, particles: np.ndarray, excavation: Task, root: Path) -> Task:
    """Levelling from a measured excavation result (``particles``: the model's reconstruction of it):
    target the flat surface at its mean height."""
    level = float(np.mean(measured))
    root.mkdir(parents=True, exist_ok=True)
    np.save(root / "level_target.npy", np.full(excavation.grid.shape, level))
    np.save(root / "initial_particles.npy", particles)
    spec = TaskSpec(
        name=f"level-after-{excavation.name}",
        kind="level",
        scene=excavation.spec.scene,
        description=f"level the measured result of {excavation.name} to its mean height",
        initial_particles="initial_particles.npy",
        target="level_target.npy",
        reference_m=level,
        grid=GridSpec.of(excavation.grid),
        height_map=excavation.spec.height_map,
        features=excavation.spec.features,
    )
    return Task(spec, root)


def _prediction_error(pred: np.ndarray, measured: np.ndarray) -> float:
    return float(np.mean(np.abs(pred - measured)))


def run_loop(
    settings: ZenohSettings,
    prefix: str,
    task_name: str,
    rounds: int,
    config: LoopConfig,
    *,
    out: Path | None = None,
    wait_s: float = 10.0,
    echo: Callable[[str], None] = print,
) -> Path:
    """The `celebi-agent loop` command; returns the report folder."""
    from agents.loop_model import ModelProcess
    from agents.loop_plots import save_loss_plot, save_round_plot
    from celebi.sim import load_scene, with_overrides
    from hw.config import load_hardware_config

    task = Task.load(task_name)
    if task.kind != "excavate":
        raise ConfigError(f"the loop starts from an excavation task; {task.name} is a {task.kind} task")
    report = report_dir(out, f"loop-{task.name}")
    report.mkdir(parents=True, exist_ok=True)
    hardware = load_hardware_config(config.hardware_config)
    scene = with_overrides(load_scene(task.scene_path()), **config.model.scene_overrides)
    records: list[RoundRecord] = []
    # the model builds in its own process while the client finds the agents and measures
    model = ModelProcess(config, scene, hardware).start(wait=False)
    with (
        sigterm_ends_cleanly(),
        closing(model),
        CelebiClient(settings, prefix) as client,
        ExitStack() as reservation,
    ):
        client.wait_for(("robot", "camera"), timeout_s=wait_s)
        # the cell is this loop's from its first capture to its last: no other client digs or captures
        # between its rounds (renewed while the model optimises; it ends with this process or its token)
        reservation.enter_context(client.reserved(renew=True))
        ppc = scene.soil.particles_per_cell
        echo(f"agents found under {prefix}; the model ({ppc} per cell) builds in its own process")
        measured = measure(client, task.grid, echo).heights
        n_particles = model.n_particles()
        np.save(report / "measured_initial.npy", measured)
        phases = [("excavate", task, config.excavate, rounds)]
        if config.level_rounds:
            phases.append(("level", None, config.level, config.level_rounds))
        index = 0
        for phase, phase_task, pc, n_rounds in phases:
            if phase_task is None:
                start = model.restart_from(measured, task.grid, seed=index + 1)
                phase_task = level_task_from(measured, start, task, report / "level-task")
            skill = phase_task.skill
            theta = np.zeros(skill.n_params) if pc.theta0 is None else np.asarray(pc.theta0, dtype=float)
            skill.plan(theta)
            if config.method == "causal":
                echo(f"causal map of {phase_task.name} on the loop's model (cached after the first estimate)")
            model.begin_phase(phase_task, measured)
            for _ in range(n_rounds):
                index += 1
                rdir = report / f"round-{index}-{phase}"
                rdir.mkdir(parents=True, exist_ok=True)
                model.restart_from(measured, phase_task.grid, seed=index)
                desc = f"round {index} ({phase}): optimising Θ ({config.method})"
                theta, losses, reasons = model.optimise(theta, pc.iterations, seed=index, desc=desc)
                echo(f"round {index} ({phase}): Θ = {np.round(theta, 3).tolist()}; predicting both timings")
                ideal, planned = model.predict(theta)
                bag = rdir / "bag" if config.record else None
                recorder = Recorder(client.session, client.keys, bag).start() if bag is not None else None
                try:
                    ack, result, meas = execute_measured(client, skill, theta, phase_task.grid, echo)
                    err_ideal = _prediction_error(ideal.heights, meas.heights)
                    err_planned = _prediction_error(planned.heights, meas.heights)
                    metrics = Scoring(phase_task.kind, phase_task.grid, phase_task).metrics_msg(
                        meas.heights,
                        result.request_id,
                        index,
                        {
                            "predicted_loss_ideal_m": ideal.loss,
                            "predicted_loss_planned_m": planned.loss,
                            "prediction_error_ideal_m": err_ideal,
                            "prediction_error_planned_m": err_planned,
                        },
                    )
                    publish_own(client.session, client.keys, "measure/metrics", metrics, recorder)
                finally:
                    if recorder is not None:
                        recorder.stop()
                measured = meas.heights
                rec = RoundRecord(
                    phase=phase,
                    index=index,
                    theta=theta.tolist(),
                    optimised_losses=losses,
                    measured_loss=metrics.loss_m,
                    predicted_loss_ideal=ideal.loss,
                    predicted_loss_planned=planned.loss,
                    prediction_error_ideal_m=err_ideal,
                    prediction_error_planned_m=err_planned,
                    prediction_floor_ideal_m=ideal.floor_m,
                    prediction_floor_planned_m=planned.floor_m,
                    measured_features=m.features_dict(metrics.features),
                    target_features=m.features_dict(metrics.target_features),
                    execution=result_dict(ack, result),
                    bag=str(bag) if bag is not None else None,
                    method=config.method,
                    guidance=reasons,
                )
                records.append(rec)
                for name, h in (
                    ("measured", measured),
                    ("predicted_ideal", ideal.heights),
                    ("predicted_planned", planned.heights),
                ):
                    np.save(rdir / f"{name}.npy", h)
                save_round_plot(
                    rdir / "heights.png",
                    phase_task,
                    measured,
                    ideal.heights,
                    planned.heights,
                    title=f"round {index} ({phase})",
                )
                (rdir / "round.json").write_text(json.dumps(rec.__dict__, indent=2))
                echo(
                    f"round {index} ({phase}): measured loss {rec.measured_loss * 1e3:.2f} mm; predicted "
                    f"{rec.predicted_loss_ideal * 1e3:.2f} mm (ideal timing) / "
                    f"{rec.predicted_loss_planned * 1e3:.2f} mm (planned); prediction error "
                    f"{rec.prediction_error_ideal_m * 1e3:.2f} / "
                    f"{rec.prediction_error_planned_m * 1e3:.2f} mm (predictions: mean of "
                    f"{config.model.samplings} samplings of the model's soil, {format_floor(ideal.floor_m)})"
                )
                save_loss_plot(report / "loss.png", records)
                (report / "loop.json").write_text(
                    json.dumps(
                        {
                            "task": task.name,
                            "method": config.method,
                            "model_particles": n_particles,
                            "rounds": [r.__dict__ for r in records],
                        },
                        indent=2,
                    )
                )
    return report
