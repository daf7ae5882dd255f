"""One optimisation run: a task, a method, a seed → one record per epoch.

The methods and their rules are `celebi.optim.methods` (one table, one ask-and-tell object per
method; docs/optimisation.md): ``rmsprop-0.1``, ``rmsprop-0.01`` (Eq. 2, fixed α, G = identity),
``causal`` (α and G from the causal guidance and the task's causal map), ``cma-es`` (at the same
simulator cost: `celebi.experiments.budget`), and ``<gradient method>+smoothed`` (the same rule on
the smoothed gradient of `celebi.tasks.estimators`; an epoch then costs one gradient and 2K
forward rollouts, all counted in ``rollouts``). This module is the driver every user shares —
`celebi optimise`, `celebi experiment` and the closed loop (`run_epochs`): each epoch it asks the
optimiser for Θ, rolls it out (`celebi.tasks.rollout`, with the gradient for the gradient methods)
and tells it the result.

An epoch is one rollout, or with ``settings.samplings = K`` an expected rollout over the seed's K
environment draws (`celebi.tasks.rollout.expected_rollout`): the loss, features and gradient of the
mean height map, its floor and the spread of the K losses recorded beside it. Its record holds the
loss and features of the Θ rolled out, the best loss so far, Θ, the gradient, the step sizes and
signs used, the levelling phase, the wall time, the CPU time of the process (all its threads: on a
shared machine the figure that says what the run costs alone), the rollouts used so far and their
cost in forward-rollout equivalents (``cost_fre``, machine-independent: `celebi.experiments.budget`). The
seed fixes Θ0 (`initial_theta`) and the environment sample (`celebi.tasks.environment`), the same
for every method; the environment is held fixed through a run, so the loss a method sees is a
deterministic function of Θ and the comparison measures the optimisers, not the noise.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import get_type_hints

import numpy as np

from celebi.config_io import validate_config
from celebi.errors import ConfigError
from celebi.experiments.budget import DEFAULT_GRADIENT_COST_RATIO, check_ratio, cma_evaluations, epoch_cost
from celebi.optim.guidance import ExcavationGuidanceConfig, LevellingGuidanceConfig
from celebi.optim.methods import (
    COMPARISON,
    EXPERIMENT_METHODS,
    GRADIENT_METHODS,
    METHODS,
    CausalGuide,
    Evaluation,
    Method,
    Optimiser,
    make_optimiser,
)
from celebi.optim.methods import method as method_row
from celebi.sim.batch import batch_size
from celebi.tasks import Task, expected_rollout, rollout_many
from celebi.tasks.environment import EnvironmentNoise, environment_draws
from celebi.tasks.estimators import GradientEstimator, estimate_gradient
from celebi.tasks.rollout import read_starts

__all__ = ["COMPARISON", "EXPERIMENT_METHODS", "GRADIENT_METHODS", "METHODS", "EpochRecord", "MethodRun",
           "RunSettings", "causal_guide", "initial_theta", "optimise", "run_epochs", "run_method"]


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
    cost_fre: float | None = None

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
    gradient_cost_ratio: float = DEFAULT_GRADIENT_COST_RATIO

    CONFIGS = ("noise", "excavation", "levelling", "estimator")

    def __post_init__(self) -> None:
        if not 1 <= int(self.samplings) <= 64:
            raise ConfigError(f"samplings must lie in [1, 64], got {self.samplings}")
        self.gradient_cost_ratio = check_ratio(self.gradient_cost_ratio)

    def to_dict(self) -> dict:
        """Everything but the epochs, as plain data (what an experiment records with its runs)."""
        return {name: getattr(self, name).model_dump(mode="json") for name in self.CONFIGS} | {
            "cma_sigma0": self.cma_sigma0, "samplings": int(self.samplings),
            "gradient_cost_ratio": float(self.gradient_cost_ratio)}

    @classmethod
    def from_dict(cls, epochs: int, data: dict) -> RunSettings:
        """The settings `to_dict` recorded (a run is made with what its experiment recorded)."""
        types = get_type_hints(cls)
        return cls(epochs=epochs, cma_sigma0=data["cma_sigma0"], samplings=int(data.get("samplings", 1)),
                   gradient_cost_ratio=data.get("gradient_cost_ratio", DEFAULT_GRADIENT_COST_RATIO),
                   **{name: validate_config(types[name], data[name], f"run setting {name}")
                      for name in cls.CONFIGS})


def _features(result) -> dict:
    f = result.features.to_dict()
    return _finite({k: f[k] for k in type(result.features).NAMES} | {
        k: v for k, v in f.items() if isinstance(v, bool)})


def _record(epoch, result, best, t0, rollouts, cost_fre, share: float = 1.0, **extra) -> EpochRecord:
    """An epoch's record; ``share``: this run's part of the time since ``t0`` (1/R of R runs in
    lockstep, which share the simulator's launches)."""
    wall0, cpu0 = t0
    return EpochRecord(epoch=epoch, loss_m=float(result.loss), best_loss_m=float(best),
                       theta=[float(t) for t in result.theta], features=_features(result),
                       wall_time_s=(time.perf_counter() - wall0) * share,
                       cpu_time_s=(time.process_time() - cpu0) * share,
                       rollouts=rollouts, floor_m=result.floor_m, loss_spread_m=result.loss_spread_m,
                       cost_fre=float(cost_fre), **extra)


def causal_guide(task: Task, causal_map, settings: RunSettings | None = None,
                 initial_features=None, method: Method | None = None) -> CausalGuide:
    """The causal guidance of ``task``: its map and target features, the guidance configs of
    ``settings`` (default: the defaults) with an ablation ``method``'s changes laid over them, and for
    levelling the features of the start state (``initial_features``) the phases of Table I compare with."""
    settings = settings or RunSettings()
    levelling = settings.levelling if method is None else method.levelling_config(settings.levelling)
    return CausalGuide(task.kind, causal_map, task.target_features(), initial_features, settings.excavation,
                       levelling)


def run_epochs(task: Task, optimiser: Optimiser, sim, epochs: int, *, envs=(None,), starts=None,
               estimator: GradientEstimator | None = None, rng: np.random.Generator | None = None,
               on_epoch=None, gradient_cost_ratio: float = DEFAULT_GRADIENT_COST_RATIO) -> list[EpochRecord]:
    """``epochs`` ask-roll-out-tell steps of ``optimiser`` on ``task`` from the draws ``envs`` (and
    their start soils ``starts``, default the task's); one record per epoch.

    A gradient method's epoch is one gradient estimate (``estimator``; default reverse mode) at
    the Θ it asks; CMA-ES's one forward expected rollout — on a batch simulator with one draw, the
    running generation's candidates are asked and rolled out a batch at a time (`rollout_many`)
    and told one per epoch, as they would be alone. Each record carries the cost so far in
    forward-rollout equivalents, a gradient rollout at ``gradient_cost_ratio``: what the epochs ran
    (`epoch_cost` of the estimate's forward rollouts — K untaped passes where K > 1 draws did not fit
    one batch with their tapes, none where they did)."""
    estimator = estimator or GradientEstimator()
    rng = rng if rng is not None else np.random.default_rng(0)
    envs = list(envs)
    t0, records, spent = (time.perf_counter(), time.process_time()), [], 0.0
    # a population method on a batch simulator, one draw per candidate: as many of the running
    # generation's candidates at a time as the batch holds (asked together, told one by one as before)
    batched = (not optimiser.method.needs_gradient and batch_size(sim) > 1 and len(envs) == 1
               and (starts is None or len(starts) == 1))
    ready: list = []  # (Θ, its result) asked and rolled out, not told yet
    for epoch in range(1, epochs + 1):
        if batched:
            if not ready:
                thetas = optimiser.ask(min(batch_size(sim), epochs - epoch + 1))
                per_theta = None if starts is None else list(starts) * len(thetas)
                results = rollout_many(task, thetas, envs * len(thetas), sim=sim, starts=per_theta)
                ready = list(zip(thetas, results, strict=True))
            theta, result = ready.pop(0)
            grad, cost = None, result.samplings
            spent += epoch_cost(False, result.samplings, gradient_cost_ratio)
        else:
            (theta,) = optimiser.ask(1)
            if optimiser.method.needs_gradient:
                estimate = estimate_gradient(task, theta, sim, estimator, rng, envs=envs, starts=starts)
                result, grad = estimate.result, estimate.grad
                cost = result.samplings + estimate.forward_rollouts  # its untaped passes and probes
                spent += epoch_cost(True, result.samplings, gradient_cost_ratio, estimate.forward_rollouts)
            else:
                result = expected_rollout(task, theta, envs, sim=sim, starts=starts)
                grad, cost = None, result.samplings
                spent += epoch_cost(False, result.samplings, gradient_cost_ratio)
        records.append(_tell(optimiser, epoch, theta, result, grad, cost, t0, spent, on_epoch))
    return records


def _tell(optimiser: Optimiser, epoch: int, theta, result, grad, cost: int, t0, spent: float, on_epoch,
          share: float = 1.0) -> EpochRecord:
    """Tell ``optimiser`` the epoch's result and make its record (passed to ``on_epoch``)."""
    step = optimiser.tell([Evaluation(theta, float(result.loss), grad, result.features)], cost=cost)
    extra = {}
    if grad is not None:
        extra = dict(grad=grad.tolist(), lr=None if step.lr is None else [float(a) for a in step.lr],
                     signs=None if step.signs is None else [int(v) for v in step.signs], phase=step.phase,
                     reasons=list(step.reasons))
    rec = _record(epoch, result, optimiser.best.loss, t0, optimiser.cost, spent, share, **extra)
    if on_epoch is not None:
        on_epoch(rec)
    return rec


@dataclass
class MethodRun:
    """A finished run: its records and the optimiser (its recommendation, best and state)."""

    records: list[EpochRecord]
    optimiser: Optimiser


def run_method(task: Task, method: str, seed: int, sim, settings: RunSettings | None = None,
               causal_map=None, on_epoch=None) -> MethodRun:
    """Run ``method`` on ``task`` from the seed's Θ0 and environment at the budget of
    ``settings.epochs`` gradient epochs: a gradient method runs that many epochs, CMA-ES as many
    forward rollouts as they cost (`celebi.experiments.budget.cma_evaluations`), planned so that it
    learns from every one."""
    plan = _plan_run(task, method, seed, sim, settings, causal_map)
    records = run_epochs(task, plan.optimiser, sim, plan.epochs, envs=plan.envs, estimator=plan.estimator,
                         rng=plan.rng, on_epoch=on_epoch,
                         gradient_cost_ratio=plan.settings.gradient_cost_ratio)
    return MethodRun(records, plan.optimiser)


@dataclass
class _RunPlan:
    """What `run_method` sets up for a (task, method, seed) before its first epoch."""

    optimiser: Optimiser
    epochs: int
    envs: list
    estimator: GradientEstimator
    rng: np.random.Generator
    settings: RunSettings


def _plan_run(task: Task, method: str, seed: int, sim, settings: RunSettings | None, causal_map) -> _RunPlan:
    m = method_row(method, EXPERIMENT_METHODS)
    settings = settings or RunSettings()
    if settings.epochs < 1:
        raise ConfigError(f"epochs must be >= 1, got {settings.epochs}")
    if m.needs_causal_map and causal_map is None:
        raise ConfigError("the causal method needs the task's causal map")
    envs = environment_draws(int(seed), settings.samplings, settings.noise)
    guide = None
    if m.needs_causal_map:
        initial = None
        if task.kind == "level":  # Table I compares with the settled start state
            initial = task.features(read_starts(task, sim, envs).mean(axis=0))
        guide = causal_guide(task, causal_map, settings, initial, m)
    epochs = settings.epochs
    if not m.needs_gradient:
        epochs = cma_evaluations(settings.epochs, settings.samplings, settings.gradient_cost_ratio)
    optimiser = make_optimiser(method, initial_theta(task.skill.n_params, seed), seed=seed, guide=guide,
                               cma_sigma0=settings.cma_sigma0, evaluations=epochs, allowed=EXPERIMENT_METHODS)
    estimator = settings.estimator if m.smoothed else GradientEstimator()
    rng = np.random.default_rng([int(seed), 11])  # the smoothed estimator's directions
    return _RunPlan(optimiser, epochs, envs, estimator, rng, settings)


def run_methods(task: Task, method: str, seeds: Sequence[int], sim, settings: RunSettings | None = None,
                causal_map=None, on_epoch=None) -> list[MethodRun]:
    """`run_method` for several seeds of one method, in lockstep on a batch simulator: each epoch,
    every run asks its Θ and all of them are rolled out together (`rollout_many`, with dL/dΘ for a
    gradient method), then each is told its own result. The same records as one run at a time, to
    rounding (the rollouts are the same; their launches are shared). Runs one at a time instead
    where lockstep does not apply: a simulator of one environment, K > 1 draws per epoch, or the
    smoothed estimator (its probes batch inside each run). ``on_epoch(i, record)`` with i the
    seed's index. Each record's times are its share (1/R) of the lockstep's."""
    seeds = [int(s) for s in seeds]
    settings = settings or RunSettings()
    m = method_row(method, EXPERIMENT_METHODS)
    if batch_size(sim) == 1 or settings.samplings != 1 or m.smoothed or len(seeds) == 1:
        return [run_method(task, method, seed, sim, settings, causal_map,
                           None if on_epoch is None else (lambda rec, i=i: on_epoch(i, rec)))
                for i, seed in enumerate(seeds)]
    plans = [_plan_run(task, method, seed, sim, settings, causal_map) for seed in seeds]
    ratio, share = settings.gradient_cost_ratio, 1.0 / len(seeds)
    t0 = (time.perf_counter(), time.process_time())
    records: list[list[EpochRecord]] = [[] for _ in seeds]
    spent = [0.0] * len(seeds)
    for epoch in range(1, plans[0].epochs + 1):
        thetas = [plan.optimiser.ask(1)[0] for plan in plans]
        results = rollout_many(task, thetas, [plan.envs[0] for plan in plans], sim=sim,
                               with_grad=m.needs_gradient)
        for i, (plan, theta, result) in enumerate(zip(plans, thetas, results, strict=True)):
            grad = None if result.grad_theta is None else np.asarray(result.grad_theta, dtype=float)
            spent[i] += epoch_cost(m.needs_gradient, result.samplings, ratio, result.untaped_forwards)
            report = None if on_epoch is None else (lambda rec, i=i: on_epoch(i, rec))
            records[i].append(_tell(plan.optimiser, epoch, theta, result, grad, result.samplings, t0,
                                    spent[i], report, share))
    return [MethodRun(recs, plan.optimiser) for recs, plan in zip(records, plans, strict=True)]


def optimise(task: Task, method: str, seed: int, sim, settings: RunSettings | None = None, causal_map=None,
             on_epoch=None) -> list[EpochRecord]:
    """The records of `run_method`."""
    return run_method(task, method, seed, sim, settings, causal_map, on_epoch).records
