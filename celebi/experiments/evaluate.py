"""The loss a run reached, read on environment draws no run optimised on.

A run's best training loss is the luckiest of its rollouts on one fixed draw of its seed: at the
CPU profile the same Θ rolled out from another lattice sampling changes the height map by about
1.7 mm mean |Δh|, as much as the differences between methods (issue 30). So each finished run's
**final** Θ (the optimiser's recommendation: what one would execute) and its **best** Θ (the best
rollout of its training) are rolled out again from ``draws`` fresh environment draws — seeds
`EVAL_SEED_OFFSET` + seed, disjoint from the experiment seeds (0 …) and from the causal maps'
(10,000 + k) — and measured on the mean height map (`celebi.tasks.expected_rollout`). Every method
of a seed is evaluated on the same draws, so the comparison stays paired; the methods are ranked
by the final Θ's evaluated loss, with that reading's floor beside it.
"""

from __future__ import annotations

import time

import numpy as np
from pydantic import Field

from celebi.config_io import ConfigModel
from celebi.tasks import expected_rollout
from celebi.tasks.environment import EnvironmentNoise, EnvironmentSample

#: evaluation draws of seed s are `EnvironmentSample(EVAL_SEED_OFFSET + s, noise, d)`
EVAL_SEED_OFFSET = 20_000


class EvaluationConfig(ConfigModel):
    """How finished runs are re-read (part of an experiment's settings: changing it reruns)."""

    draws: int = Field(4, ge=1, le=64, description="fresh environment draws per evaluated Θ")


def evaluation_draws(seed: int, draws: int, noise: EnvironmentNoise | None = None) -> list[EnvironmentSample]:
    """The evaluation draws of ``seed``: never the ones a run optimised on (those are seed's own)."""
    noise = noise or EnvironmentNoise()
    return [EnvironmentSample(EVAL_SEED_OFFSET + int(seed), noise, d) for d in range(int(draws))]


def _read(task, theta: np.ndarray, envs, sim) -> dict:
    result = expected_rollout(task, theta, envs, sim=sim)
    losses = np.asarray(result.sample_losses, float)
    return {"theta": [float(t) for t in theta], "loss_m": float(result.loss),
            "mean_draw_loss_m": float(losses.mean()), "draw_losses_m": [float(v) for v in losses],
            "floor_m": result.floor_m, "features": {
                k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                for k, v in result.features.to_dict().items()}}


def evaluate_run(task, final_theta, best_theta, seed: int, sim, config: EvaluationConfig,
                 noise: EnvironmentNoise | None = None) -> dict:
    """The final and best Θ read on the seed's evaluation draws (one reading when they are equal);
    ``loss_m`` is the mean map's loss (the yardstick an epoch uses), ``mean_draw_loss_m`` the mean of
    the single draws' losses; the cost in forward rollouts and CPU seconds beside them."""
    envs = evaluation_draws(seed, config.draws, noise)
    t0 = time.process_time()
    final_theta, best_theta = np.asarray(final_theta, float), np.asarray(best_theta, float)
    final = _read(task, final_theta, envs, sim)
    same = bool(np.array_equal(final_theta, best_theta))
    best = final if same else _read(task, best_theta, envs, sim)
    return {"draws": int(config.draws), "seed": EVAL_SEED_OFFSET + int(seed), "final": final, "best": best,
            "best_is_final": same, "rollouts": config.draws * (1 if same else 2),
            "cpu_time_s": time.process_time() - t0}
