"""The comparison's methods as one table, and one ask-and-tell optimiser object per run.

Every method — ``causal``, ``rmsprop-0.1``, ``rmsprop-0.01``, ``cma-es`` and the ``+smoothed``
variants of the gradient methods — is an `Optimiser` with the same small interface::

    opt = make_optimiser("causal", theta0, seed=1, guide=CausalGuide(...))
    while budget_left:
        (theta,) = opt.ask(1)                 # the Θ to roll out next
        ...                                   # the caller's rollout: loss, dL/dΘ, features
        step = opt.tell([Evaluation(theta, loss, grad, features)], cost=rollouts_used)
    opt.recommendation()                      # the Θ to execute

The caller owns the rollouts (`celebi.tasks.rollout`, at any number of environment draws), so
`celebi optimise`, `celebi experiment` and the closed loop drive the very same optimiser, and a
batch of environments or a budget counted in rollouts is the caller's choice, not the method's.

- Gradient methods (`GradientOptimiser`): Eq. 2 on `RMSprop`, one Θ per step (``ask(n)`` always
  answers the one Θ the next step starts from); ``causal`` takes α and G from a `CausalGuide`.
  A ``+smoothed`` variant is the same rule: the caller passes the smoothed gradient
  (`celebi.tasks.estimators`), which is what `Method.smoothed` tells it.
- ``cma-es`` (`CMAESOptimiser`): the `cma` package's strategy; Θ0 is injected as the first
  candidate of the first generation (so every method's first rollout is the same, and CMA-ES
  learns from it), then each generation's candidates in order; a generation is told once all its
  candidates are. Given its budget (``evaluations``), the generations are sized so that every
  rollout is told: a remainder of at least μ candidates is a last, smaller generation, a smaller
  one joins the last full generation (`generation_sizes`). Why: a rollout the method paid for and
  did not learn from is compute the comparison charged it for nothing (issue 30).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from celebi.errors import ConfigError
from celebi.optim.guidance import (
    EXCAVATION_DEFAULTS,
    LEVELLING_DEFAULTS,
    ExcavationGuidanceConfig,
    Guidance,
    LevellingGuidanceConfig,
    excavation_guidance,
    levelling_guidance,
)
from celebi.optim.rmsprop import RMSprop

Rule = Literal["rmsprop", "causal", "cma-es"]


@dataclass(frozen=True)
class Method:
    """One row of the method table: its name, its rule, RMSprop's α, whether its gradient is the
    smoothed one, and (an ablation of causal guidance) the levelling-guidance settings it changes."""

    name: str
    rule: Rule
    lr: float | None = None
    smoothed: bool = False
    levelling: tuple[tuple[str, object], ...] = ()
    ace_samples: int | None = None  # its causal maps estimated with this many samples per intervention

    def levelling_config(self, base: LevellingGuidanceConfig) -> LevellingGuidanceConfig:
        """``base`` with this method's changes laid over it (validated: an ablation is a valid rule)."""
        if not self.levelling:
            return base
        from celebi.config_io import validate_config

        changes = {k: list(v) if isinstance(v, tuple) else v for k, v in self.levelling}  # (hashable here)
        return validate_config(LevellingGuidanceConfig, base.model_dump() | changes,
                               f"the levelling guidance of {self.name}")

    @property
    def needs_gradient(self) -> bool:
        return self.rule != "cma-es"

    @property
    def needs_causal_map(self) -> bool:
        return self.rule == "causal"


_COMPARED = (
    Method("causal", "causal", lr=0.1),
    Method("rmsprop-0.1", "rmsprop", lr=0.1),
    Method("rmsprop-0.01", "rmsprop", lr=0.01),
    Method("cma-es", "cma-es"),
)
#: every method by name: the comparison's, then the smoothed-gradient variants
METHOD_TABLE: dict[str, Method] = {m.name: m for m in _COMPARED} | {
    f"{m.name}+smoothed": Method(f"{m.name}+smoothed", m.rule, m.lr, smoothed=True)
    for m in _COMPARED if m.needs_gradient
}
#: the paper's methods and CMA-ES: the default comparison
COMPARISON = tuple(m.name for m in _COMPARED)
GRADIENT_METHODS = tuple(m.name for m in _COMPARED if m.needs_gradient)
METHODS = tuple(METHOD_TABLE)

#: causal guidance with one levelling rule changed at a time: the ablation that asks which rule makes
#: it lose on level-1 (docs/optimisation.md §7, "Ablation"). Each is the frozen rule but for the change
#: its name says; none is a method of the comparison.
ABLATIONS: dict[str, Method] = {m.name: m for m in (
    # the phase still picks which parameters move and by α_phase; the loss gradient picks the way
    Method("causal@gradient-direction", "causal", lr=0.1, levelling=(("direction", "gradient"),)),
    # the invented fixed step of the phase rule, a third of it
    Method("causal@alpha-phase-0.03", "causal", lr=0.1, levelling=(("alpha_phase", 0.03),)),
    # Peak Pushed Back carries the peak only: no step is taken for the hole's area
    Method("causal@no-hole-goal", "causal", lr=0.1, levelling=(("pushed_back_goals", ("peak_start_m",)),)),
    # the map's estimate: three times the environment samples per intervention (and its cost)
    Method("causal@ace-samples-9", "causal", lr=0.1, ace_samples=9),
)}
#: every method an experiment can run: the table's and the ablations
EXPERIMENT_METHODS = METHODS + tuple(ABLATIONS)


def method(name: str, allowed: Sequence[str] = METHODS) -> Method:
    """The method called ``name``; anything not in ``allowed`` is a `ConfigError` naming them."""
    if name not in allowed:
        raise ConfigError(f"method must be one of {', '.join(allowed)}, got {name!r}")
    return METHOD_TABLE.get(name) or ABLATIONS[name]


@dataclass
class Evaluation:
    """One rolled-out Θ: its loss (m), dL/dΘ (gradient methods) and features (the causal guide's)."""

    theta: np.ndarray
    loss: float
    grad: np.ndarray | None = None
    features: object = None


@dataclass(frozen=True)
class Step:
    """What a `tell` decided, for the epoch's record: α and G of the step (None: the method's own),
    the levelling phase and the guidance's reasons."""

    lr: np.ndarray | None = None
    signs: np.ndarray | None = None
    phase: str | None = None
    reasons: tuple[str, ...] = ()


@dataclass
class CausalGuide:
    """The causal guidance of one task: its kind, the causal map, the target features and (levelling)
    the features of the start state the phases compare with (`celebi.optim.guidance`)."""

    kind: Literal["excavate", "level"]
    causal_map: object
    target_features: object
    initial_features: object = None
    excavation: ExcavationGuidanceConfig = EXCAVATION_DEFAULTS
    levelling: LevellingGuidanceConfig = LEVELLING_DEFAULTS

    def __post_init__(self) -> None:
        if self.causal_map is None:
            raise ConfigError("the causal method needs the task's causal map")
        if self.kind == "level" and self.initial_features is None:
            raise ConfigError("the levelling guidance needs the features of the start state")

    def decide(self, features, theta: np.ndarray) -> Guidance:
        """α and G for the step from ``theta``, whose rollout measured ``features``."""
        if self.kind == "excavate":
            names = type(features).NAMES
            now = dict(zip(names, features.as_array().tolist(), strict=True))
            target = dict(zip(names, self.target_features.as_array().tolist(), strict=True))
            return excavation_guidance(self.causal_map, now, target, self.excavation, theta=theta)
        return levelling_guidance(self.causal_map, features, self.initial_features, self.levelling,
                                  theta=theta)


class Optimiser:
    """The interface every method has: `ask`, `tell`, the best evaluation so far, the cost so far."""

    method: Method

    def __init__(self, method: Method) -> None:
        self.method = method
        self.best: Evaluation | None = None
        self.cost = 0  # rollouts told so far

    def ask(self, n: int = 1) -> list[np.ndarray]:
        raise NotImplementedError

    def tell(self, evaluations: Sequence[Evaluation], cost: int = 1) -> Step:
        """Take the evaluations of the Θs asked (in their order); ``cost``: the rollouts they used."""
        if not evaluations:
            raise ConfigError("tell needs at least one evaluation")
        if int(cost) < 0:
            raise ConfigError(f"cost must be >= 0 rollouts, got {cost}")
        self.cost += int(cost)
        for e in evaluations:
            if not math.isfinite(e.loss):
                raise ConfigError(f"the loss told must be finite, got {e.loss}")
            if self.best is None or e.loss < self.best.loss:
                self.best = e
        return self._tell(list(evaluations))

    def _tell(self, evaluations: list[Evaluation]) -> Step:
        raise NotImplementedError

    def recommendation(self) -> np.ndarray:
        """The Θ to execute after the last step."""
        raise NotImplementedError

    def state(self) -> dict:
        """A summary of the method's internal state, for the run's record (plain data)."""
        return {}


class GradientOptimiser(Optimiser):
    """Eq. 2 on RMSprop (β 0.9): the method's fixed α, or α and G from the causal guide."""

    def __init__(self, method: Method, theta0, guide: CausalGuide | None = None) -> None:
        super().__init__(method)
        if method.needs_causal_map and guide is None:
            raise ConfigError("the causal method needs the task's causal map")
        self.guide = guide if method.needs_causal_map else None
        self.theta = _theta(theta0)
        self.rmsprop = RMSprop(lr=method.lr)

    def ask(self, n: int = 1) -> list[np.ndarray]:
        _check_n(n)
        return [self.theta.copy()]

    def _tell(self, evaluations: list[Evaluation]) -> Step:
        if len(evaluations) != 1:
            raise ConfigError(f"a gradient method takes one evaluation per step, got {len(evaluations)}")
        e = evaluations[0]
        if e.grad is None:
            raise ConfigError(f"{self.method.name} needs dL/dΘ in the evaluation it is told")
        step = Step()
        if self.guide is not None:
            g = self.guide.decide(e.features, self.theta)
            step = Step(lr=g.lr, signs=g.signs, phase=g.phase, reasons=tuple(g.reasons))
        self.theta = self.rmsprop.step(self.theta, e.grad, lr=step.lr, signs=step.signs)
        return step

    def recommendation(self) -> np.ndarray:
        return self.theta.copy()

    def state(self) -> dict:
        v = self.rmsprop.v
        return {"theta": [float(t) for t in self.theta], "lr": self.method.lr,
                "rmsprop_v": None if v is None else [float(x) for x in np.atleast_1d(v)]}


def generation_sizes(evaluations: int, popsize: int, mu: int) -> list[int]:
    """Generation sizes that spend exactly ``evaluations`` candidates and tell every one of them.

    Full generations of ``popsize``; a remainder r ≥ μ is one more generation of r (`cma` takes a
    generation of any size ≥ μ, its parents); r < μ joins the last full generation (λ + r). A budget
    under μ is one generation that cannot be told (too few candidates to select μ parents from)."""
    if evaluations < 1:
        raise ConfigError(f"evaluations must be >= 1 rollout, got {evaluations}")
    sizes = [popsize] * (evaluations // popsize)
    rest = evaluations - popsize * len(sizes)
    if rest >= mu or (rest and not sizes):
        sizes.append(rest)
    elif rest:
        sizes[-1] += rest
    return sizes


class CMAESOptimiser(Optimiser):
    """CMA-ES (`celebi.optim.cmaes`) on Θ ∈ [−1, 1]^n, asked one candidate at a time.

    ``evaluations``: the rollouts it will be given (its budget); the generations are then planned
    to tell every one (`generation_sizes`). Without it every generation has the package's size and
    a budget that ends mid-generation leaves that generation untold."""

    def __init__(self, method: Method, theta0, seed: int, sigma0: float = 0.5,
                 popsize: int | None = None, evaluations: int | None = None) -> None:
        from celebi.optim.cmaes import strategy

        super().__init__(method)
        theta0 = _theta(theta0)
        self.theta0 = np.clip(theta0, -1.0, 1.0)
        self.es = strategy(theta0, seed, sigma0, popsize)
        # `cma` draws its samples from numpy's global random state, which its constructor seeds: each
        # optimiser keeps its own copy, so that runs side by side (`run_methods`) do not draw from one
        self._random_state = np.random.get_state()
        self.es.inject([self.theta0], force=True)   # Θ0 is the first generation's first candidate
        self.evaluations = None if evaluations is None else int(evaluations)
        self._sizes = (None if evaluations is None
                       else generation_sizes(self.evaluations, self.es.popsize, self.es.sp.weights.mu))
        self._generation: list = []   # the candidates of the running generation, as cma gave them
        self._asked = 0               # how many of them were asked
        self._losses: list[float] = []
        self._first = True            # the next candidate is the injected Θ0
        self.told = 0                 # candidates told to cma so far

    def _next_generation_size(self) -> int:
        if self._sizes is None:
            return self.es.popsize
        generation = self.es.countiter
        if generation >= len(self._sizes):
            raise ConfigError(f"cma-es was asked for more than its {self.evaluations} evaluations")
        return self._sizes[generation]

    def ask(self, n: int = 1) -> list[np.ndarray]:
        _check_n(n)
        if self._asked == len(self._generation):
            with self._own_random_state():
                generation = self.es.ask(self._next_generation_size())
            self._generation, self._asked, self._losses = generation, 0, []
        chunk = self._generation[self._asked: self._asked + n]
        start, self._asked = self._asked, self._asked + len(chunk)
        out = [np.clip(np.asarray(x, float), -1.0, 1.0) for x in chunk]
        if self._first and start == 0:      # cma returns the injected Θ0 unchanged: roll out Θ0 itself
            out[0], self._first = self.theta0.copy(), False
        return out

    def _tell(self, evaluations: list[Evaluation]) -> Step:
        self._losses.extend(float(e.loss) for e in evaluations)
        if len(self._losses) > self._asked:
            raise ConfigError(f"told {len(self._losses)} losses for {self._asked} candidates asked")
        if len(self._losses) == len(self._generation) and len(self._losses) >= self.es.sp.weights.mu:
            with self._own_random_state():
                self.es.tell(self._generation, list(self._losses))
            self.told += len(self._losses)
            self._generation, self._asked, self._losses = [], 0, []
        return Step()

    def recommendation(self) -> np.ndarray:
        return (self.theta0 if self.best is None else np.asarray(self.best.theta, float)).copy()

    @contextlib.contextmanager
    def _own_random_state(self):
        """numpy's global random state is this optimiser's while `cma` draws, and the caller's after."""
        outside = np.random.get_state()
        np.random.set_state(self._random_state)
        try:
            yield
        finally:
            self._random_state = np.random.get_state()
            np.random.set_state(outside)

    def state(self) -> dict:
        return {"generations_told": int(self.es.countiter), "evaluations_told": int(self.told),
                "evaluations_untold": len(self._losses),  # evaluated, their generation not complete
                "popsize": int(self.es.popsize), "mu": int(self.es.sp.weights.mu),
                "generation_sizes": self._sizes, "sigma": float(self.es.sigma),
                "mean": [float(v) for v in np.clip(self.es.mean, -1.0, 1.0)]}


def make_optimiser(name: str, theta0, *, seed: int = 0, guide: CausalGuide | None = None,
                   cma_sigma0: float = 0.5, allowed: Sequence[str] = METHODS,
                   evaluations: int | None = None) -> Optimiser:
    """The optimiser of method ``name`` from Θ0 (``seed``: CMA-ES's; ``guide``: the causal method's;
    ``evaluations``: CMA-ES's budget in rollouts, so that it can tell every one)."""
    m = method(name, allowed)
    if m.rule == "cma-es":
        return CMAESOptimiser(m, theta0, seed, cma_sigma0, evaluations=evaluations)
    return GradientOptimiser(m, theta0, guide)


def _theta(theta0) -> np.ndarray:
    theta = np.atleast_1d(np.asarray(theta0, dtype=float))
    if theta.ndim != 1 or not np.all(np.isfinite(theta)):
        raise ConfigError(f"theta0 must be a vector of finite numbers, got {theta.tolist()}")
    return theta


def _check_n(n: int) -> None:
    if int(n) < 1:
        raise ConfigError(f"ask needs n >= 1, got {n}")


__all__ = ["ABLATIONS", "COMPARISON", "EXPERIMENT_METHODS", "GRADIENT_METHODS", "METHODS", "METHOD_TABLE",
           "CausalGuide", "CMAESOptimiser",
           "Evaluation", "GradientOptimiser", "Method", "Optimiser", "Step", "generation_sizes",
           "make_optimiser", "method"]
