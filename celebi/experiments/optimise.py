"""One optimisation run: a task, a method, a seed → one record per epoch.

Methods (docs/optimisation.md):

- ``rmsprop-0.1``, ``rmsprop-0.01``: Eq. 2 with a fixed α and G = identity (the paper's baselines);
- ``causal``: Eq. 2 with α and G from the causal guidance (`celebi.optim.guidance`) and the
  task's causal map (`celebi.causal.interventions.causal_map`, cached);
- ``cma-es``: `celebi.optim.cmaes` at the same number of rollouts;
- ``<gradient method>+smoothed``: the same rule on the smoothed gradient of
  `celebi.tasks.estimators` (reverse mode corrected by differences along ``settings.estimator``'s
  random directions), the remedy for the avalanche steps reverse mode does not see; an epoch then
  costs one gradient and 2K forward rollouts, all counted in ``rollouts``.

An epoch is one rollout (with the gradient for the gradient methods), or with ``settings.samplings
= K`` an expected rollout over the seed's K environment draws (`celebi.tasks.rollout.expected_rollout`):
the loss, features and gradient of the mean height map, its floor and the spread of the K losses
recorded beside it. Its record holds the loss and features of the Θ rolled out, the best loss so
far, Θ, the gradient, the step sizes and signs used, the levelling phase, the wall time, the CPU
time of the process (all its threads: on a shared machine the figure that says what the run costs
alone) and the rollouts used so far. The seed fixes Θ0 (`initial_theta`) and the environment
sample (`celebi.tasks.environment`), the same for every method; the environment is held fixed
through a run, so the loss a method sees is a deterministic function of Θ and the comparison
measures the optimisers, not the noise.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import get_type_hints

import numpy as np

from celebi.config_io import validate_config
from celebi.errors import ConfigError
from celebi.optim import RMSprop
from celebi.optim.cmaes import cma_es
from celebi.optim.guidance import (
    ExcavationGuidanceConfig,
    LevellingGuidanceConfig,
    excavation_guidance,
    levelling_guidance,
)
from celebi.tasks import Task, expected_rollout
from celebi.tasks.environment import EnvironmentNoise, environment_draws
from celebi.tasks.estimators import GradientEstimator, estimate_gradient
from celebi.tasks.rollout import read_starts

GRADIENT_METHODS = ("causal", "rmsprop-0.1", "rmsprop-0.01")
#: the paper's methods and CMA-ES: the default comparison
COMPARISON = (*GRADIENT_METHODS, "cma-es")
#: every method: the comparison's, then the smoothed-gradient variants
METHODS = (*COMPARISON, *(f"{m}+smoothed" for m in GRADIENT_METHODS))


def initial_theta(n_params: int, seed: int) -> np.ndarray:
    """Θ0 of a seed: uniform in [−0.8, 0.8]^n (inside the box, so no parameter starts pinned)."""
    return np.random.default_rng([int(seed), n_params, 7]).uniform(-0.8, 0.8, n_params)


def _finite(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


@dataclass
class EpochRecord:
    epoch: int
    loss_m: float
    best_loss_m: float
    theta: list[float]
    features: dict
    wall_time_s: float
    cpu_time_s: float
    rollouts: int
    grad: list[float] | None = None
    lr: list[float] | None = None
    signs: list[int] | None = None
    phase: str | None = None
    reasons: list[str] = field(default_factory=list)
    floor_m: float | None = None
    loss_spread_m: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class RunSettings:
    """What a run needs besides task, method and seed."""

    epochs: int = 20
    noise: EnvironmentNoise = field(default_factory=EnvironmentNoise)
    excavation: ExcavationGuidanceConfig = field(default_factory=ExcavationGuidanceConfig)
    levelling: LevellingGuidanceConfig = field(default_factory=LevellingGuidanceConfig)
    cma_sigma0: float = 0.5
    estimator: GradientEstimator = field(default_factory=lambda: GradientEstimator(method="smoothed"))
    samplings: int = 1

    CONFIGS = ("noise", "excavation", "levelling", "estimator")

    def __post_init__(self) -> None:
        if not 1 <= int(self.samplings) <= 64:
            raise ConfigError(f"samplings must lie in [1, 64], got {self.samplings}")

    def to_dict(self) -> dict:
        """Everything but the epochs, as plain data (what an experiment records with its runs)."""
        return {name: getattr(self, name).model_dump(mode="json") for name in self.CONFIGS} | {
            "cma_sigma0": self.cma_sigma0, "samplings": int(self.samplings)}

    @classmethod
    def from_dict(cls, epochs: int, data: dict) -> RunSettings:
        """The settings `to_dict` recorded (a run is made with what its experiment recorded)."""
        types = get_type_hints(cls)
        return cls(epochs=epochs, cma_sigma0=data["cma_sigma0"], samplings=int(data.get("samplings", 1)),
                   **{name: validate_config(types[name], data[name], f"run setting {name}")
                      for name in cls.CONFIGS})


def _features(result) -> dict:
    f = result.features.to_dict()
    return _finite({k: f[k] for k in type(result.features).NAMES} | {
        k: v for k, v in f.items() if isinstance(v, bool)})


def _record(epoch, result, best, t0, rollouts, **extra) -> EpochRecord:
    wall0, cpu0 = t0
    return EpochRecord(epoch=epoch, loss_m=float(result.loss), best_loss_m=float(best),
                       theta=[float(t) for t in result.theta], features=_features(result),
                       wall_time_s=time.perf_counter() - wall0, cpu_time_s=time.process_time() - cpu0,
                       rollouts=rollouts, floor_m=result.floor_m, loss_spread_m=result.loss_spread_m, **extra)


def optimise(task: Task, method: str, seed: int, sim, settings: RunSettings | None = None, causal_map=None,
             on_epoch=None) -> list[EpochRecord]:
    """Run ``method`` on ``task`` from the seed's Θ0 and environment for ``settings.epochs`` rollouts."""
    if method not in METHODS:
        raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    settings = settings or RunSettings()
    if settings.epochs < 1:
        raise ConfigError(f"epochs must be >= 1, got {settings.epochs}")
    base, _, variant = method.partition("+")
    estimator = settings.estimator if variant == "smoothed" else GradientEstimator()
    if base == "causal" and causal_map is None:
        raise ConfigError("the causal method needs the task's causal map")
    envs = environment_draws(int(seed), settings.samplings, settings.noise)
    theta = initial_theta(task.skill.n_params, seed)
    t0, records, best = (time.perf_counter(), time.process_time()), [], math.inf

    def emit(rec: EpochRecord) -> None:
        records.append(rec)
        if on_epoch is not None:
            on_epoch(rec)

    if method == "cma-es":
        for i, (x, report) in enumerate(cma_es(theta, settings.epochs, seed, settings.cma_sigma0), start=1):
            result = expected_rollout(task, x, envs, sim=sim)
            report(float(result.loss))
            best = min(best, result.loss)
            emit(_record(i, result, best, t0, i * len(envs)))
        return records

    opt = RMSprop(lr=0.1 if base in ("causal", "rmsprop-0.1") else 0.01)
    rng = np.random.default_rng([int(seed), 11])  # the smoothed estimator's directions
    rollouts = 0
    initial_features = None
    if base == "causal" and task.kind == "level":  # Table I compares with the settled start state
        initial_features = task.features(read_starts(task, sim, envs).mean(axis=0))
    names = type(task.target_features()).NAMES
    target = dict(zip(names, task.target_features().as_array().tolist(), strict=True))
    for epoch in range(1, settings.epochs + 1):
        estimate = estimate_gradient(task, theta, sim, estimator, rng, envs=envs)
        result, grad = estimate.result, estimate.grad
        rollouts += len(envs) + estimate.forward_rollouts
        best = min(best, result.loss)
        lr = signs = phase = None
        reasons: list[str] = []
        if base == "causal":
            if task.kind == "excavate":
                now = dict(zip(names, result.features.as_array().tolist(), strict=True))
                g = excavation_guidance(causal_map, now, target, settings.excavation, theta=theta)
            else:
                g = levelling_guidance(causal_map, result.features, initial_features, settings.levelling,
                                       theta=theta)
            lr, signs, phase, reasons = g.lr, g.signs, g.phase, g.reasons
        emit(_record(epoch, result, best, t0, rollouts, grad=grad.tolist(),
                     lr=None if lr is None else [float(a) for a in lr],
                     signs=None if signs is None else [int(s) for s in signs], phase=phase, reasons=reasons))
        theta = opt.step(theta, grad, lr=lr, signs=signs)
    return records
