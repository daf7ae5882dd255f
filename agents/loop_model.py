"""The loop's model in its own process, so that the client's Zenoh session stays responsive.

A Taichi compile or kernel holds the GIL for seconds, and a process that holds it longer than
Zenoh's link lease loses its links: its peers see its liveliness token go, and a robot it
drives stops (docs/protocol.md, "Known limits"). So the loop's client computes nothing heavy
itself: `ModelProcess` runs a `LoopModel` — the model of the soil (`agents.model.SoilModel`),
the causal map of the running phase and its optimiser (`agents.loop_optim`) — in a worker process
(`agents.worker`), and the client's thread waits on the pipe without the GIL. The calls are the
loop's steps, in the loop's order, so the loop's results are those of the same model in the
client's process.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from agents.model import Prediction, SoilModel
from agents.worker import WorkerProcess
from celebi.perception import HeightMapGrid
from celebi.tasks.task import Task
from hw.config import HardwareConfig

if TYPE_CHECKING:
    from agents.loop import LoopConfig


class LoopModel:
    """What the model process holds: the model of the soil, and the running phase's task and optimiser."""

    def __init__(self, config: LoopConfig, scene, grid: HeightMapGrid, hardware: HardwareConfig, height_map):
        """``height_map``: the task's `HeightMapSpec` (its ``kernel_spacings``)."""
        self.config = config
        self.model = SoilModel(
            scene,
            grid,
            hardware,
            arch=config.model.arch,
            precision=config.model.precision,
            kernel_spacings=height_map.kernel_spacings,
        )
        self.task: Task | None = None
        self.optimiser = None

    def n_particles(self) -> int:
        return self.model.n

    def restart_from(self, heights: np.ndarray, seed: int) -> np.ndarray:
        """Rebuild the model's soil from a measured height map; returns the particles."""
        return self.model.restart_from(heights, seed=seed, samplings=self.config.model.samplings)

    def begin_phase(self, task: Task, measured: np.ndarray) -> None:
        """The phase's optimiser; for the causal method with the phase's causal map on this model."""
        from agents.loop_optim import PhaseOptimiser
        from celebi.causal.interventions import causal_map

        c = self.config
        cmap = initial = None
        if c.method == "causal":
            cmap = causal_map(task, sim=self.model.sim, config=c.causal)
            if task.kind == "level":
                initial = task.features(measured)
        self.task = task
        self.optimiser = PhaseOptimiser(c.method, task, cmap, initial, c.cma_sigma0)

    def optimise(self, theta: np.ndarray, iterations: int, seed: int, desc: str):
        """(Θ, the loss of each model rollout, the guidance's last reasons) from ``theta``."""
        theta, losses = self.optimiser.optimise(self.model, theta, iterations, seed=seed, desc=desc)
        return theta, losses, list(self.optimiser.reasons)

    def predict(self, theta: np.ndarray) -> tuple[Prediction, Prediction]:
        """The phase's skill at Θ with the ideal and with the planned timing: the mean maps over the
        model's samplings of the measured soil, with their floors."""
        skill, target = self.task.skill, self.task.target
        return (self.model.predict_mean(skill, theta, target),
                self.model.predict_mean(skill, theta, target, planned=True))


class ModelProcess(WorkerProcess):
    """A `LoopModel` in its worker process: the same methods, computed there, at nice 10 — its
    kernels would otherwise take the CPU from the client's Zenoh threads (measured at load 10: the
    client's threads stalled up to 1.9 s while the model ran at the client's niceness, and its links
    to other peers dropped once)."""

    nice = 10

    def __init__(self, config: LoopConfig, scene, grid: HeightMapGrid, hardware: HardwareConfig, height_map):
        super().__init__("celebi-loop-model", LoopModel, config, scene, grid, hardware, height_map)

    def n_particles(self) -> int:
        return self.call("n_particles")

    def restart_from(self, heights: np.ndarray, seed: int) -> np.ndarray:
        return self.call("restart_from", heights, seed)

    def begin_phase(self, task: Task, measured: np.ndarray) -> None:
        self.call("begin_phase", Task(task.spec, task.root), measured)  # its spec, not what it cached

    def optimise(self, theta: np.ndarray, iterations: int, seed: int, desc: str):
        return self.call("optimise", theta, iterations, seed, desc)

    def predict(self, theta: np.ndarray) -> tuple[Prediction, Prediction]:
        return self.call("predict", theta)
