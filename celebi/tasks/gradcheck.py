"""Whole-skill gradient check, in the spirit of ``torch.autograd.gradcheck``.

`check_gradient` compares dL/dΘ from reverse mode (`rollout_with_grad`: height-map VJP →
simulator → skill Jacobian) with central differences of the very same loss,
(L(Θ + ε eₙ) − L(Θ − ε eₙ)) / 2ε, at one or more step sizes ε, and reports the cosine between the
two vectors and on how many parameters their signs agree. The differences run the real rollout,
step-count rounding included, as an optimiser would meet it.

With ``samples = K`` both sides are read off the mean height map of the same K environment
samples (`celebi.tasks.environment.EnvironmentSample` seeds 0 … K−1, `expected_rollout`): the
reverse-mode side is the gradient of the mean map's loss, the difference side that of the same
loss at Θ ± ε from the same K starts (common random numbers) — the number an optimiser with K
draws decides on. The loss is reported with its floor (`celebi.perception.floor`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from tqdm.auto import tqdm

from celebi.errors import ConfigError
from celebi.tasks.environment import EnvironmentSample
from celebi.tasks.estimators import GradientEstimator, estimate_gradient
from celebi.tasks.rollout import expected_rollout, rollout, rollout_many, rollout_with_grad
from celebi.tasks.task import Task


@dataclass(frozen=True)
class GradientCheck:
    """Reverse mode against central differences for one task and Θ (losses in metres)."""

    task: str
    theta: np.ndarray
    names: tuple[str, ...]
    samples: int
    loss: float
    analytic: np.ndarray
    finite_differences: dict[float, np.ndarray] = field(default_factory=dict)
    estimator: str = "exact"
    floor_m: float | None = None

    def cosine(self, eps: float) -> float:
        """Cosine between the reverse-mode gradient and the central differences at ``eps``."""
        a, f = self.analytic, self.finite_differences[eps]
        norm = np.linalg.norm(a) * np.linalg.norm(f)
        return float(a @ f / norm) if norm > 0 else float("nan")

    def signs_agree(self, eps: float) -> int:
        """Parameters on which reverse mode and the differences at ``eps`` have the same sign."""
        return int(np.sum(np.sign(self.analytic) == np.sign(self.finite_differences[eps])))

    def to_dict(self) -> dict:
        return {
            "task": self.task,
            "theta": self.theta.tolist(),
            "parameters": list(self.names),
            "samples": self.samples,
            "estimator": self.estimator,
            "loss_m": self.loss,
            "floor_m": self.floor_m,
            "analytic": self.analytic.tolist(),
            "finite_differences": {
                str(eps): {"gradient": fd.tolist(), "cosine": self.cosine(eps),
                           "signs_agree": self.signs_agree(eps)}
                for eps, fd in self.finite_differences.items()
            },
        }

    @classmethod
    def from_dict(cls, data: dict) -> GradientCheck:
        """The inverse of `to_dict` (to re-render a saved report)."""
        fd = {float(e): np.array(v["gradient"], dtype=float) for e, v in data["finite_differences"].items()}
        return cls(task=data["task"], theta=np.array(data["theta"], dtype=float),
                   names=tuple(data["parameters"]), samples=int(data["samples"]), loss=float(data["loss_m"]),
                   analytic=np.array(data["analytic"], dtype=float), finite_differences=fd,
                   estimator=data.get("estimator", "exact"), floor_m=data.get("floor_m"))

    def table(self) -> str:
        """A plain-text table: one row per parameter, then the cosine and sign agreement per ε."""
        steps = list(self.finite_differences)
        head = f"{'parameter':<12}{'reverse mode':>14}" + "".join(f"{f'FD ε={e:g}':>14}" for e in steps)
        rows = [head]
        for n, name in enumerate(self.names):
            rows.append(f"{name:<12}{self.analytic[n]:>14.5g}"
                        + "".join(f"{self.finite_differences[e][n]:>14.5g}" for e in steps))
        rows.append(f"{'cosine':<26}" + "".join(f"{self.cosine(e):>14.3f}" for e in steps))
        rows.append(f"{'signs agree':<26}"
                    + "".join(f"{f'{self.signs_agree(e)}/{len(self.names)}':>14}" for e in steps))
        return "\n".join(rows)


def _environments(samples: int) -> list[EnvironmentSample | None]:
    if samples < 1:
        raise ConfigError(f"samples must be >= 1, got {samples}")
    return [None] if samples == 1 else [EnvironmentSample(seed) for seed in range(samples)]


def check_inputs(task: Task, theta: Sequence[float], eps: Sequence[float]) -> tuple[np.ndarray, list[float]]:
    """Θ as an array and the step sizes, validated: every Θ ± ε inside [−1, 1] (before any simulation)."""
    theta = np.asarray(theta, dtype=float)
    names = task.skill.param_names
    if theta.shape != (len(names),):
        raise ConfigError(f"theta must have {len(names)} entries ({', '.join(names)}), got {theta.size}")
    steps = [float(e) for e in eps]
    for e in steps:
        if not 0 < e <= 1:
            raise ConfigError(f"eps must lie in (0, 1], got {e}")
        reach = np.abs(theta) + e
        if np.any(reach > 1):
            n = int(np.argmax(reach))
            raise ConfigError(f"theta[{n}] ({names[n]}) = {theta[n]} ± eps {e} leaves [-1, 1]; "
                              "use a smaller eps or a Θ further inside")
    return theta, steps


def check_gradient(
    task: Task,
    theta: Sequence[float],
    eps: Sequence[float] = (0.05, 0.15),
    sim=None,
    samples: int = 1,
    progress: bool = False,
    estimator: GradientEstimator | None = None,
    seed: int = 0,
) -> GradientCheck:
    """dL/dΘ of ``task`` at ``theta`` by ``estimator`` (default: reverse mode) against central
    differences at each ``eps``.

    ``samples = 1`` uses the task's nominal start; ``samples = K`` averages both sides over K
    environment samples (see the module docstring). Every Θ ± ε must lie in [−1, 1]. ``seed``
    draws the smoothed estimator's directions.
    """
    estimator = estimator if estimator is not None else GradientEstimator()
    rng = np.random.default_rng(seed)
    theta, steps = check_inputs(task, theta, eps)
    names = task.skill.param_names
    envs = _environments(samples)
    grads, forwards = estimator.rollouts(len(names))
    sides = [(e, n, sign) for e in steps for n in range(len(names)) for sign in (1.0, -1.0)]
    if sim is None:  # the differences' rollouts in batches (one draw each: `rollout_many`)
        from celebi.sim import load_scene
        from celebi.tasks.rollout import default_batch_size, make_simulator

        n_particles = task.n_particles(load_scene(task.scene_path()))
        sim = make_simulator(task, n_envs=default_batch_size(len(sides) if len(envs) == 1 else len(envs),
                                                             n_particles))
    total = len(envs) * (grads + forwards + len(sides))
    bar = tqdm(total=total, desc=f"gradient check {task.name}", unit="rollout", disable=not progress)
    estimate = estimate_gradient(task, theta, sim, estimator, rng, envs=envs)
    bar.update(len(envs) * (grads + forwards))
    losses = {}
    if len(envs) == 1:  # Θ ± ε eₙ, every side its own rollout, as many at a time as the simulator holds
        thetas = [theta + sign * e * np.eye(len(names))[n] for e, n, sign in sides]
        results = rollout_many(task, thetas, envs * len(thetas), sim=sim,
                               on_result=lambda i, r: bar.update())
        losses = {side: r.loss for side, r in zip(sides, results, strict=True)}
    else:  # each side an expected rollout over the K draws (which a batch simulator runs together)
        for e, n, sign in sides:
            delta = np.eye(len(names))[n] * e
            losses[e, n, sign] = expected_rollout(task, theta + sign * delta, envs, sim=sim).loss
            bar.update(len(envs))
    fd = {e: np.array([(losses[e, n, 1.0] - losses[e, n, -1.0]) / (2 * e) for n in range(len(names))])
          for e in steps}
    bar.close()
    return GradientCheck(task=task.name, theta=theta, names=tuple(names), samples=len(envs),
                         loss=estimate.result.loss, analytic=estimate.grad, finite_differences=fd,
                         estimator=estimator.method, floor_m=estimate.result.floor_m)


@dataclass(frozen=True)
class LossScan:
    """The loss along one parameter around Θ, with reverse-mode slopes at a few of the points."""

    task: str
    theta: np.ndarray
    parameter: str
    offsets: np.ndarray
    losses: np.ndarray
    slopes: dict[float, float]

    def to_dict(self) -> dict:
        return {"task": self.task, "theta": self.theta.tolist(), "parameter": self.parameter,
                "offsets": self.offsets.tolist(), "losses_m": self.losses.tolist(),
                "slopes": {str(k): v for k, v in self.slopes.items()}}

    def plot(self, path) -> None:
        """Loss (mm) against the offset, each reverse-mode slope drawn as a short tangent."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 3.6))
        ax.plot(self.offsets, self.losses * 1e3, "k.-", lw=0.8, ms=3, label="rollout loss")
        half = 0.04 * (self.offsets[-1] - self.offsets[0])
        for i, (x0, slope) in enumerate(self.slopes.items()):
            y0 = float(np.interp(x0, self.offsets, self.losses))
            xs = np.array([x0 - half, x0 + half])
            label = "reverse-mode slope" if i == 0 else None
            ax.plot(xs, (y0 + slope * (xs - x0)) * 1e3, "r-", lw=2, label=label)
        ax.set_xlabel(f"offset of θ_{self.parameter} from Θ")
        ax.set_ylabel("L1 loss (mm)")
        ax.set_title(f"{self.task}: loss along θ_{self.parameter}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)


def scan_loss(task: Task, theta: Sequence[float], parameter: str, half_width: float, points: int, sim,
              slopes_at: int = 5, env: EnvironmentSample | None = None, progress: bool = False) -> LossScan:
    """``points`` rollouts along ``parameter`` over Θ ± ``half_width`` and reverse-mode slopes at
    ``slopes_at`` of them (evenly spread): where the two disagree, the loss has steps reverse mode
    cannot see."""
    names = task.skill.param_names
    if parameter not in names:
        raise ConfigError(f"parameter must be one of {', '.join(names)}, got {parameter!r}")
    theta, _ = check_inputs(task, theta, [half_width])
    n = names.index(parameter)
    offsets = np.linspace(-half_width, half_width, points)
    e = np.eye(len(names))[n]
    bar = tqdm(offsets, desc=f"scan {task.name}", unit="rollout", disable=not progress)
    losses = np.array([rollout(task, theta + t * e, sim=sim, env=env).loss for t in bar])
    picks = offsets[np.linspace(0, points - 1, slopes_at).round().astype(int)] if slopes_at else []
    slopes = {}
    for t in picks:
        slopes[float(t)] = float(rollout_with_grad(task, theta + t * e, sim=sim, env=env).grad_theta[n])
    return LossScan(task.name, theta, parameter, offsets, losses, slopes)
