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

import dataclasses
import json
from collections.abc import Callable
from contextlib import ExitStack, closing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field, field_validator, model_validator

from agents.execute import Scoring, execute_measured, measure, report_dir, result_dict, sigterm_ends_cleanly
from agents.transport import messages as m
from agents.transport.client import CelebiClient
from agents.transport.recorder import Recorder, publish_own
from agents.transport.zenoh_config import ZenohSettings
from celebi.causal.ace import AceConfig
from celebi.config_io import ConfigModel, load_config_over_defaults
from celebi.errors import ConfigError
from celebi.identify.fit import check_parameter_names
from celebi.identify.parameters import DEFAULT_PARAMETERS
from celebi.perception.floor import DECISION_FLOOR_M, format_floor
from celebi.sim.runtime import Arch
from celebi.tasks.task import GridSpec, Task, TaskSpec

DEFAULT_LOOP_CONFIG = Path(__file__).with_name("defaults") / "loop.toml"


class PhaseConfig(ConfigModel):
    iterations: Annotated[int, Field(ge=0, le=1000)] = 3  # model rollouts (with dL/dΘ) per round
    theta0: list[float] | None = None  # start Θ (default: zeros)


class ModelConfig(ConfigModel):
    """The optimiser's model: the task's scene with these overrides (e.g. a coarser sampling)."""

    arch: Arch = "auto"  # CUDA where there is one, else the CPU (celebi.sim.runtime.resolve_arch)
    precision: str = "f32"
    deterministic: bool = False  # one CPU thread: bit-identical rollouts and fits (tests)
    scene_overrides: dict[str, dict] = Field(default_factory=dict)
    # the predictions are the mean of this many samplings of the measured soil (the optimiser's
    # rollouts use the first): the prediction's floor falls as 1/√K (celebi.perception.floor) ...
    samplings: Annotated[int, Field(ge=1, le=64)] = 8
    # ... and while it is above max_floor_mm, of further samplings, a batch of the model's environments
    # at a time, up to max_samplings (= samplings: K fixed) — celebi.tasks.reading.rollout_to_floor
    max_samplings: Annotated[int, Field(ge=1, le=64)] = 16
    max_floor_mm: Annotated[float, Field(gt=0.0, le=10.0)] = DECISION_FLOOR_M * 1e3

    def floor_reading(self) -> dict:
        """`SoilModel.predict`'s reading to the floor: ``max_floor_m``, ``max_samplings``."""
        return {"max_floor_m": self.max_floor_mm * 1e-3, "max_samplings": self.max_samplings}

    @model_validator(mode="after")
    def _max_samplings_from_samplings(self) -> ModelConfig:
        if self.max_samplings < self.samplings:
            raise ValueError(f"model.max_samplings = {self.max_samplings} must lie in "
                             f"[model.samplings = {self.samplings}, 64]: a prediction only adds samplings")
        return self


class LoopIdentifyConfig(ConfigModel):
    """After each measurement the model's soil is refitted to every execution measured so far
    (`celebi.identify`), so the next Θ is optimised on the soil the world showed. ``enabled``:
    off, the model keeps the scene's soil throughout. ``after_last_round``: also refit after the last
    round, whose fit no round uses (the costliest refit of a run: every execution; off by default —
    ``celebi-agent calibrate soil --bags`` fits the round bags offline). The rest is
    `celebi.identify.IdentifyConfig`'s, sized for a round: a few steps, no loss profiles (``celebi-agent
    calibrate soil`` reports those)."""

    enabled: bool = True
    after_last_round: bool = False
    parameters: list[str] = Field(default_factory=lambda: list(DEFAULT_PARAMETERS))
    # each iterate but the last rolls out every execution so far with its gradient along the robot's real
    # timing (~350 steps for an excavation, 33-44 s at 2 particles per cell on 2 loaded cores): a few a round
    iterations: Annotated[int, Field(ge=1, le=200)] = 3
    learning_rate: Annotated[float, Field(gt=0.0, le=1.0)] = 0.15
    # the fit's reading is the mean of K maps (floor ÷ √K), in batches of the model's environments: the
    # demo's refit read at a floor of 0.53-0.56 mm with K = 1, 0.35-0.36 with 4, 0.26 with 8; its steps'
    # gradient from the first ``gradient_samplings`` of them (None: all K; 8 with all: 22 min here)
    samplings: Annotated[int, Field(ge=1, le=16)] = 8
    gradient_samplings: Annotated[int | None, Field(ge=1, le=16)] = 4
    profile_points: Annotated[int, Field(ge=0, le=21)] = 0

    @model_validator(mode="after")
    def _gradient_within_samplings(self) -> LoopIdentifyConfig:
        if self.gradient_samplings is not None and self.gradient_samplings > self.samplings:
            raise ValueError(f"identify.gradient_samplings = {self.gradient_samplings} must lie in "
                             f"[1, identify.samplings = {self.samplings}]")
        return self

    @field_validator("parameters")
    @classmethod
    def _known_parameters(cls, names: list[str]) -> list[str]:
        return check_parameter_names(names)

    def identify_config(self, seed: int):
        from celebi.identify import IdentifyConfig

        return IdentifyConfig(parameters=tuple(self.parameters), iterations=self.iterations,
                              learning_rate=self.learning_rate, samplings=self.samplings,
                              gradient_samplings=self.gradient_samplings, noise_samplings=self.samplings,
                              profile_points=self.profile_points,
                              seed=seed)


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
    identify: LoopIdentifyConfig = LoopIdentifyConfig()
    record: bool = True
    hardware_config: str | None = None  # the robot agent's hw settings and cell (default: packaged)
    # the cell the agents run (a packaged name or a cell TOML, e.g. a calibration file): its frames plan
    # the model's robot path and its [soil] starts the model's soil (default: the hardware config's)
    cell: str | None = None


    @field_validator("method")
    @classmethod
    def _known_method(cls, name: str) -> str:
        from celebi.optim import COMPARISON

        if name not in COMPARISON:
            raise ValueError(f"must be one of {', '.join(COMPARISON)}, got {name!r}")
        return name


def load_loop_config(path: str | Path | None = None) -> LoopConfig:
    """The packaged ``agents/defaults/loop.toml`` with the file at ``path`` laid over it, table by table:
    a loop TOML lists only what differs (a ``[model]`` table of its own keeps the packaged model's
    2 particles per cell unless it sets ``particles_per_cell``)."""
    return load_config_over_defaults(LoopConfig, DEFAULT_LOOP_CONFIG, path, "loop config")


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
    prediction_samplings_ideal: int  # the samplings each prediction read to reach its floor
    prediction_samplings_planned: int
    measured_features: dict
    target_features: dict
    execution: dict
    bag: str | None
    method: str
    guidance: list[str]  # the causal guidance's last decision per parameter (causal method)
    # the soil the next round's model holds: refitted to every execution so far (None: not refitted)
    identified: dict[str, float] | None = None
    identification: dict | None = None  # its losses before / after the fit and their floor (m)
    # the soil this round's predictions were made with (the start's, or the last round's refit)
    model_soil: dict[str, float] | None = None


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


def round_execution(model, task: Task, theta: np.ndarray, before: np.ndarray, after: np.ndarray,
                    bag: Path | None, request_id: str, dt_s: float, index: int):
    """The round's execution for the soil's refit: read from its bag (the joint states the robot went
    through) when it recorded one, else the robot's planned path of Θ (what it executes unless
    stopped); the soil before is the measurement the round started from."""
    from celebi.identify import Execution

    name = f"round-{index}"
    if bag is not None:
        from agents.recorded_executions import executions_from_bag

        found = [e for e in executions_from_bag(bag, task.grid, dt_s, heights_before=before)
                 if e.meta["request_id"] == request_id]
        if found:
            return dataclasses.replace(found[0], name=name)
    return Execution(name=name, grid=task.grid, heights_before=before, heights_after=after,
                     tool_poses=model.planned_poses(theta), dt_s=dt_s,
                     meta={"request_id": request_id, "path": "planned"})


def loop_hardware(config: LoopConfig, cell: str | Path | None = None):
    """The hardware the loop's model and robot path use: ``config``'s hardware config, with ``cell``
    (a cell TOML or packaged name; default ``config.cell``) as its cell when one is given."""
    from hw.config import load_hardware_config

    hardware = load_hardware_config(config.hardware_config)
    cell = config.cell if cell is None else cell
    if cell is not None:
        from celebi.cell import load_cell

        hardware = hardware.replace(cell=load_cell(cell))
    return hardware


def model_scene(task: Task, hardware, config: LoopConfig):
    """The loop model's scene: the task's, with the cell's identified soil, then the loop's own
    ``[model] scene_overrides``."""
    from celebi.sim import load_scene
    from celebi.sim.config import with_cell_soil

    return with_cell_soil(load_scene(task.scene_path()), hardware.cell, config.model.scene_overrides)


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

    task = Task.load(task_name)
    if task.kind != "excavate":
        raise ConfigError(f"the loop starts from an excavation task; {task.name} is a {task.kind} task")
    report = report_dir(out, f"loop-{task.name}")
    report.mkdir(parents=True, exist_ok=True)
    hardware = loop_hardware(config)
    scene = model_scene(task, hardware, config)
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
        index, executions = 0, []
        total_rounds = sum(n for *_, n in phases)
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
                model_soil = model.soil(config.identify.parameters)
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
                identified = identification = None
                if config.identify.enabled:
                    executions.append(round_execution(model, phase_task, theta, measured, meas.heights,
                                                      bag, result.request_id, scene.time.dt, index))
                if config.identify.enabled and (index < total_rounds or config.identify.after_last_round):
                    echo(f"round {index} ({phase}): refitting the model's soil to {len(executions)} "
                         f"execution(s) ({', '.join(config.identify.parameters)})")
                    fit = model.refit(executions, config.identify.identify_config(seed=index))
                    (rdir / "identification.json").write_text(fit.model_dump_json(indent=2))
                    identified = dict(fit.values)
                    identification = {"loss_start_m": fit.loss_start_m, "loss_fit_m": fit.loss_fit_m,
                                      "floor_m": fit.floor_m, "loss_noise_m": fit.loss_noise_m,
                                      "executions": len(executions)}
                    echo(f"round {index} ({phase}): model soil now "
                         + ", ".join(f"{k} {v:.3g}" for k, v in identified.items())
                         + f" (fit loss {fit.loss_start_m * 1e3:.2f} → {fit.loss_fit_m * 1e3:.2f} mm, "
                         f"{format_floor(fit.floor_m)})")
                elif config.identify.enabled:
                    echo(f"round {index} ({phase}): the last round; its soil refit, which no round uses, "
                         "is skipped ([identify] after_last_round)")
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
                    prediction_samplings_ideal=ideal.samplings,
                    prediction_samplings_planned=planned.samplings,
                    measured_features=m.features_dict(metrics.features),
                    target_features=m.features_dict(metrics.target_features),
                    execution=result_dict(ack, result),
                    bag=str(bag) if bag is not None else None,
                    method=config.method,
                    guidance=reasons,
                    identified=identified,
                    identification=identification,
                    model_soil=model_soil,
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
                    f"{rec.prediction_error_planned_m * 1e3:.2f} mm (predictions: means of "
                    f"{ideal.samplings} / {planned.samplings} samplings of the model's soil, "
                    f"{format_floor(ideal.floor_m)} / {format_floor(planned.floor_m)})"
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
        for line in round_table(records):
            echo(line)
    return report


def round_table(records: list[RoundRecord]) -> list[str]:
    """Per round: the prediction errors of both timings against the prediction's floor, and the soil
    the model predicted with (the start's in round 1, then each round's refit)."""
    lines = ["round  phase     prediction error ideal / planned (mm)  floor (mm)  model soil predicted with"]
    for r in records:
        floor = "—" if r.prediction_floor_planned_m is None else f"{r.prediction_floor_planned_m * 1e3:.2f}"
        soil = ", ".join(f"{k} {v:.3g}" for k, v in (r.model_soil or {}).items()) or "—"
        lines.append(f"{r.index:>5}  {r.phase:<8}  {r.prediction_error_ideal_m * 1e3:>17.2f} / "
                     f"{r.prediction_error_planned_m * 1e3:<18.2f}  {floor:>10}  {soil}")
    return lines
