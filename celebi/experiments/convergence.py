"""Convergence that cannot flatter: the cost to reach a loss threshold common to all methods.

The old measure (the first epoch within 5 % of a run's own total decrease of its end) rewarded a
run for stalling: no decrease, "converged" at epoch 1 — rmsprop-0.01 "beat" causal guidance on
excavate-4 that way (issue 30). Here the threshold is one number per task and seed, shared by
every method: a ``fraction`` of the **shared starting loss** L0 (every method's first rollout is
the same Θ0 on the same draws), but never below the **noise floor** of that reading (a threshold
under the floor would be reached by luck). A run reaches it at the first epoch whose best-so-far
loss is at or below it; a run that never does has not converged (None), whatever its curve does.
Where the floor is above the fraction of L0 — nothing to gain that noise could not give — there is
no threshold and convergence is not measured on that task and seed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pydantic import Field

from celebi.config_io import ConfigModel


class ConvergenceConfig(ConfigModel):
    """The common threshold: ``fraction`` of the shared starting loss, at least the floor."""

    fraction: float = Field(0.7, gt=0.0, lt=1.0, description="threshold as a fraction of the starting loss")


def common_threshold(start_loss_m: float, floor_m: float | None, config: ConvergenceConfig) -> float | None:
    """The threshold of a task and seed (m), or None where the floor leaves nothing to reach."""
    threshold = config.fraction * float(start_loss_m)
    if floor_m is not None and math.isfinite(floor_m) and floor_m >= threshold:
        return None
    return threshold


def shared_start(runs: Sequence[dict]) -> tuple[float, float | None]:
    """L0 and its floor from the runs of one task and seed (their first records are the same rollout;
    the largest is taken so that no method's threshold is easier than its own start)."""
    first = [r["records"][0] for r in runs]
    start = max(float(x["loss_m"]) for x in first)
    floors = [x.get("floor_m") for x in first if x.get("floor_m") is not None]
    return start, (max(floors) if floors else None)


def reached(run: dict, threshold: float | None) -> dict | None:
    """The first record whose best-so-far loss is ≤ ``threshold``: its epoch, cost (FRE) and
    rollouts; None if never (a stalled run does not converge) or if there is no threshold."""
    if threshold is None:
        return None
    for rec in run["records"]:
        if rec["best_loss_m"] <= threshold:
            return {"epoch": int(rec["epoch"]), "cost_fre": rec.get("cost_fre"), "rollouts": rec["rollouts"]}
    return None
