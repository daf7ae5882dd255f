"""The comparison's compute, counted in simulator cost that does not depend on the machine.

Unit: one **forward-rollout equivalent** (FRE), the simulator work of one forward rollout from one
environment draw. A rollout with the gradient (forward on the tape and its reverse pass) costs
``gradient_cost_ratio`` FRE — a number recorded with the data (`RunSettings`), not a wall time, so
the budget is the same on any machine and a reader can recount it. Its default, 4.0, is the CPU
profile's measured ratio (docs/benchmarks.md, block ``optim``: 5.7–5.9 s of process CPU with the
gradient against 1.4–1.5 s forward); the report sets the ratio the runs' own CPU times give beside
it.

Why a budget and not "the same epochs": CMA-ES's epoch is one forward rollout, a gradient
method's about four times as much, so at equal epochs CMA-ES got a quarter of the compute
(issue 30). Every method of the comparison now gets ``epochs`` gradient epochs' worth of
FRE: a plain gradient method exactly ``epochs`` epochs, CMA-ES as many forward rollouts as that
buys (`cma_evaluations`). The causal map's rollouts are forward rollouts too (`map_cost`), reported
in full and amortised over the tasks that share the map.

An epoch is charged what it ran (`epoch_cost` with the rollout's own count of untaped forward
passes): a gradient epoch of K > 1 draws runs them forward first, K FRE more, unless one batch of
the simulator held the K draws with their tapes (`celebi.tasks.rollout.expected_rollout`). The
budget is planned at the one-at-a-time cost, the same whatever the simulator's batch size.
"""

from __future__ import annotations

import math

from celebi.errors import ConfigError

#: the CPU profile's gradient-cost ratio (docs/benchmarks.md, ``optim``): the default recorded with runs
DEFAULT_GRADIENT_COST_RATIO = 4.0


def check_ratio(ratio: float) -> float:
    """The ratio, or a `ConfigError` naming it: a gradient rollout costs at least one forward one."""
    ratio = float(ratio)
    if not (math.isfinite(ratio) and 1.0 <= ratio <= 100.0):
        raise ConfigError(f"gradient_cost_ratio must lie in [1, 100] forward rollouts, got {ratio}")
    return ratio


def epoch_cost(needs_gradient: bool, samplings: int, ratio: float,
               forward_rollouts: int | None = None) -> float:
    """FRE of one epoch of K draws: K forward rollouts, or K rollouts with the gradient (taped and
    reversed, ``ratio`` FRE each); plus ``forward_rollouts``, the other forward rollouts the epoch ran.

    For a gradient epoch those are what the result reports: the untaped passes that learnt the mean
    map's dL/dh before any reverse pass (`RolloutResult.untaped_forwards`: K when K > 1 draws ran
    one at a time or in several batches, none when one batch held the K draws with their tapes) and
    the smoothed estimator's probes (`GradientEstimate.forward_rollouts` counts both). None, not known
    (the plan: `budget`), is a plain gradient epoch run one draw at a time: K untaped for K > 1, none
    for K = 1. A forward epoch's None is none."""
    k = int(samplings)
    if not needs_gradient:
        return float(k + (forward_rollouts or 0))
    if forward_rollouts is None:
        forward_rollouts = k if k > 1 else 0
    return k * check_ratio(ratio) + forward_rollouts


def budget(epochs: int, samplings: int, ratio: float) -> float:
    """The budget of every method: ``epochs`` epochs of a plain gradient method run one draw at a
    time, in FRE (``epochs`` · (K · ratio + K) for K > 1: the same on every simulator; on a batch
    that holds the K draws a gradient epoch costs K FRE less, so its ``epochs`` spend less)."""
    return epochs * epoch_cost(True, samplings, ratio)


def cma_evaluations(epochs: int, samplings: int, ratio: float) -> int:
    """The forward (expected) rollouts of K draws that `budget` buys CMA-ES (rounded down)."""
    return max(1, int(math.floor(budget(epochs, samplings, ratio) / int(samplings) + 1e-9)))


def map_cost(rollouts: int, tasks_sharing: int) -> dict:
    """A causal map's cost in FRE: in full, and amortised over the tasks that share it."""
    return {"full_fre": float(rollouts), "amortised_fre": float(rollouts) / max(1, int(tasks_sharing)),
            "tasks_sharing": int(tasks_sharing)}
