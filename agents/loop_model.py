"""The loop's model of the soil, in its own process so that the client's Zenoh session stays responsive.

The model is a thin user of the core: a simulator of the task's scene (with the loop's overrides,
e.g. a coarser sampling) whose soil is rebuilt from each measured height map
(`celebi.perception.reconstruct.reconstruct_fixed_count`: the particle count is held at the
scene's own, since a new count recompiles every Taichi kernel), rolled out by
`celebi.tasks.rollout.expected_rollout` from those start soils (all K in one batch of environments)
and optimised by the comparison's own optimiser (`celebi.optim.make_optimiser` driven by
`celebi.experiments.optimise.run_epochs`). It
predicts a skill two ways: with the paper's ideal timing (the skill's controls, the one with a
gradient) and with the robot's planned trajectory (`hw.plan_skill`'s jerk-limited joint samples,
through FK, resampled at the simulator's control step) — the timing the robot really executes.

A Taichi compile or kernel holds the GIL for seconds, and a process that holds it longer than
Zenoh's link lease loses its links: its peers see its liveliness token go, and a robot it drives
stops (docs/protocol.md, "Known limits"). So `ModelProcess` runs the `LoopModel` in a worker
process (`agents.devices.worker`), and the client's thread waits on the pipe without the GIL. The
calls are the loop's steps, in the loop's order, so the loop's results are those of the same
model in the client's process.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from agents.devices.worker import WorkerProcess
from celebi.perception import HeightMapGrid
from celebi.perception.floor import DECISION_FLOOR_M
from celebi.tasks.rollout import RolloutResult
from celebi.tasks.task import Task
from hw.config import HardwareConfig

if TYPE_CHECKING:
    from agents.loop import LoopConfig


class SoilModel:
    """A simulator of ``scene`` with the scene's particle count, restarted from measurements: the
    optimiser's rollouts run on it; the predictions over K samplings, the causal map's interventions
    and a soil fit over K > 1 samplings run on a batch simulator of the same scene (`batch_sim`: its
    K soils in the same launches), kept at the soil the first one holds."""

    def __init__(self, scene, hardware: HardwareConfig, *, arch: str = "auto", precision: str = "f32",
                 deterministic: bool = False):
        from celebi.sim import Simulator
        from hw.kinematics import CellKinematics, load_model

        self.scene, self.hardware = scene, hardware
        self.runtime = {"arch": arch, "precision": precision, "deterministic": deterministic}
        self.sim = Simulator(scene, **self.runtime)
        self.n = self.sim.n_particles
        self.starts = [self.sim.particles()]
        self.samplings = 1  # the start soils of the last restart a prediction reads first
        self._measured: tuple[np.ndarray, HeightMapGrid, int] | None = None
        self._batch = None
        self.kin = CellKinematics(
            load_model(hardware.cell.shovel.flange_T_tool), hardware.cell.container.base_T_container
        )

    @classmethod
    def of_loop(cls, config: LoopConfig, scene, hardware: HardwareConfig) -> SoilModel:
        """The model a loop of ``config`` runs (its ``[model]`` runtime) on ``scene``."""
        m = config.model
        return cls(scene, hardware, arch=m.arch, precision=m.precision, deterministic=m.deterministic)

    def batch_sim(self, n_rollouts: int | None = None):
        """The simulator that rolls out ``n_rollouts`` soils together (None: the samplings of the last
        restart): ``self.sim`` for one; else a batch simulator of the same scene
        (`celebi.tasks.default_batch_size` environments, built once, forward kernels only as long as
        nothing asks it for a gradient), set to the soil ``self.sim`` holds now — a refit changes that
        one's material and frictions, and a prediction must be made on the fitted soil."""
        from celebi.identify.parameters import apply_values, current_values
        from celebi.sim import Simulator
        from celebi.tasks.rollout import default_batch_size

        size = default_batch_size(self.samplings if n_rollouts is None else n_rollouts, self.n)
        if size == 1:
            return self.sim
        if self._batch is None or self._batch.n_envs != size:
            if self._batch is not None:
                self._batch.close()
            self._batch = Simulator(self.scene, n_envs=size, **self.runtime)
        held, wanted = current_values(self._batch), current_values(self.sim)
        changed = {name: v for name, v in wanted.items() if held.get(name) != v}
        if changed:
            apply_values(self._batch, changed)
        return self._batch

    def close(self) -> None:
        """Free both simulators' fields."""
        if self._batch is not None:
            self._batch.close()
            self._batch = None
        self.sim.close()

    def refit(self, executions, config):
        """Fit the soil to ``executions`` (`celebi.identify.identify`, at the model's particle count)
        over ``config.samplings`` reconstructions of each start — K > 1 on the batch simulator, each
        execution's soils forward and reversed in the same launches, a batch at a time — and set
        ``self.sim`` to the fit (K > 1: a fit that fails leaves ``self.sim`` as it was)."""
        from celebi.identify import identify
        from celebi.identify.parameters import apply_values

        sim = self.batch_sim(config.samplings)
        result = identify(executions, self.scene, config, sim=sim)
        if sim is not self.sim:
            apply_values(self.sim, {name: result.values[name] for name in config.parameters})
        return result

    def restart_from(self, heights: np.ndarray, grid: HeightMapGrid, seed: int = 0, samplings: int = 1):
        """Rebuild the model's soil from a measured height map, ``samplings`` ways (the first, from
        ``seed``, is the one the optimiser rolls out; predictions read all, and more if their floor asks
        for them: `start_soil`); returns the first."""
        self._measured = (np.asarray(heights, dtype=float), grid, seed)
        self.starts, self.samplings = [], samplings
        for k in range(samplings):
            self.start_soil(k)
        return self.starts[0]

    def start_soil(self, k: int) -> np.ndarray:
        """The ``k``-th reconstruction of the last measured map (seed ``seed + 1000 k``: the same soils
        whichever reading asks for them first), made when first asked for."""
        from celebi.perception.reconstruct import reconstruct_fixed_count

        if self._measured is None:
            if k == 0:
                return self.starts[0]
            raise ValueError("the model has not been restarted from a measurement: it has one start soil")
        heights, grid, seed = self._measured
        while len(self.starts) <= k:
            self.starts.append(reconstruct_fixed_count(heights, grid, self.scene, self.n,
                                                       seed + 1000 * len(self.starts)))
        return self.starts[k]

    def planned_poses(self, task: Task, theta) -> np.ndarray:
        """The tool's container-frame poses along the robot's planned trajectory of Θ, one per
        simulator control step (the timing a prediction "with the planned timing" rolls out)."""
        from celebi.sim.kinematics import resample_indices
        from hw import plan_skill

        traj = plan_skill(task.skill.waypoints(theta), self.hardware).trajectory
        samples = traj.q[resample_indices(len(traj), traj.dt_s, self.scene.time.dt)]
        return np.stack([self.kin.container_T_tool(q) for q in samples])

    def predict(self, task: Task, theta, planned: bool = False, *, max_floor_m: float = DECISION_FLOOR_M,
                max_samplings: int | None = None) -> RolloutResult:
        """The mean predicted height map over the samplings of the last restart (ideal or planned
        timing), its loss and its floor; while that floor is above ``max_floor_m``, over further
        reconstructions of the same measurement, a batch at a time, up to ``max_samplings`` in all
        (None: the restart's samplings only) — `celebi.tasks.reading.rollout_to_floor`."""
        from celebi.tasks.reading import rollout_to_floor

        poses = self.planned_poses(task, theta) if planned else None
        return rollout_to_floor(task, theta, self.batch_sim(), self.start_soil, samplings=self.samplings,
                                max_samplings=self.samplings if max_samplings is None else max_samplings,
                                max_floor_m=max_floor_m, tool_poses=poses)


class LoopModel:
    """What the model process holds: the model of the soil, and the running phase's task and guide."""

    def __init__(self, config: LoopConfig, scene, hardware: HardwareConfig):
        self.config = config
        self.model = SoilModel.of_loop(config, scene, hardware)
        self.task: Task | None = None
        self.guide = None

    def n_particles(self) -> int:
        return self.model.n

    def restart_from(self, heights: np.ndarray, grid: HeightMapGrid, seed: int) -> np.ndarray:
        """Rebuild the model's soil from a measured height map; returns the particles."""
        return self.model.restart_from(heights, grid, seed=seed, samplings=self.config.model.samplings)

    def begin_phase(self, task: Task, measured: np.ndarray) -> None:
        """The phase's task, read at the model's sampling; for the causal method its guide, from the
        phase's causal map on this model (levelling: against the features of ``measured``)."""
        from celebi.causal.interventions import causal_map
        from celebi.experiments.optimise import causal_guide

        c = self.config
        self.task = task.read_on(self.model.scene)
        self.guide = None
        if c.method == "causal":
            cmap = causal_map(task, sim=self.model.batch_sim(), config=c.causal)
            initial = task.features(measured) if task.kind == "level" else None
            self.guide = causal_guide(task, cmap, initial_features=initial)

    def optimise(self, theta: np.ndarray, iterations: int, seed: int, desc: str):
        """(Θ to execute after ``iterations`` model rollouts from ``theta`` on the first rebuilt soil,
        the loss of each rollout, the guidance's last reasons)."""
        from tqdm.auto import tqdm

        from celebi.experiments.optimise import run_epochs
        from celebi.optim import COMPARISON, make_optimiser

        c = self.config
        opt = make_optimiser(c.method, theta, seed=seed, guide=self.guide, cma_sigma0=c.cma_sigma0,
                             allowed=COMPARISON)
        with tqdm(total=iterations, desc=desc, unit="rollout") as bar:
            records = run_epochs(self.task, opt, self.model.sim, iterations, starts=self.model.starts[:1],
                                 on_epoch=lambda _: bar.update())
        reasons = records[-1].reasons if records else []
        return opt.recommendation(), [r.loss_m for r in records], list(reasons)

    def predict(self, theta: np.ndarray) -> tuple[RolloutResult, RolloutResult]:
        """The phase's skill at Θ with the ideal and with the planned timing, each read until its floor
        is at most ``[model] max_floor_mm`` (or ``max_samplings`` are read)."""
        kw = self.config.model.floor_reading()
        return (self.model.predict(self.task, theta, **kw),
                self.model.predict(self.task, theta, planned=True, **kw))

    def planned_poses(self, theta: np.ndarray) -> np.ndarray:
        return self.model.planned_poses(self.task, theta)

    def soil(self, names) -> dict[str, float]:
        """The model's soil parameters ``names`` as it holds them now (what its next prediction uses)."""
        from celebi.identify.parameters import current_values

        held = current_values(self.model.sim)
        return {name: float(held[name]) for name in names}

    def refit(self, executions, config):
        """Fit the model's soil to ``executions`` (`SoilModel.refit`); its simulators hold the fit."""
        return self.model.refit(executions, config)


class ModelProcess(WorkerProcess):
    """A `LoopModel` in its worker process: the same methods, computed there, at nice 10 — its
    kernels would otherwise take the CPU from the client's Zenoh threads (measured at load 10: the
    client's threads stalled up to 1.9 s while the model ran at the client's niceness, and its links
    to other peers dropped once)."""

    nice = 10

    def __init__(self, config: LoopConfig, scene, hardware: HardwareConfig):
        super().__init__("celebi-loop-model", LoopModel, config, scene, hardware)

    def n_particles(self) -> int:
        return self.call("n_particles")

    def restart_from(self, heights: np.ndarray, grid: HeightMapGrid, seed: int) -> np.ndarray:
        return self.call("restart_from", heights, grid, seed)

    def begin_phase(self, task: Task, measured: np.ndarray) -> None:
        self.call("begin_phase", Task(task.spec, task.root), measured)  # its spec, not what it cached

    def optimise(self, theta: np.ndarray, iterations: int, seed: int, desc: str):
        return self.call("optimise", theta, iterations, seed, desc)

    def predict(self, theta: np.ndarray) -> tuple[RolloutResult, RolloutResult]:
        return self.call("predict", theta)

    def planned_poses(self, theta: np.ndarray) -> np.ndarray:
        return self.call("planned_poses", theta)

    def soil(self, names) -> dict[str, float]:
        return self.call("soil", list(names))

    def refit(self, executions, config):
        return self.call("refit", executions, config)
