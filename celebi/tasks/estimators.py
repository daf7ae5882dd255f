"""Gradient estimators for whole-skill losses: reverse mode, and reverse mode corrected by differences.

Over a whole skill the loss L(Θ) is continuous but not smooth at the scale an optimiser steps at:
granular flow has bifurcations (a clump slides into the hole or stays on the heap, a grain
topples left or right), and each is a narrow, steep step of L along Θ. Between the steps
reverse mode is exact, but it does not see the steps, and their sum can slope the other way
(docs/simulator.md, *Gradient quality*; measured on the CPU profile: along θ_ins the loss rises
between steps of ~5·10⁻³ in Θ and falls at each, so the exact gradient points uphill on
average). What an optimiser needs is the slope of the loss smoothed over the scale of its steps,
∇L_σ(Θ) with L_σ(Θ) = E_ξ L(Θ + σξ).

``exact``: `rollout_with_grad` — one gradient rollout (with K environment draws, `expected_rollout`:
the gradient of the mean height map's loss).

``smoothed``: reverse mode plus a zeroth-order correction in a random K-dimensional subspace,

    g = ∇L(Θ) + (n/K) Σ_k [ (L(Θ + σ q_k) − L(Θ − σ q_k)) / 2σ − ∇L(Θ)·q_k ] q_k,

with q_1 … q_K orthonormal and uniformly random (a random rotation of the first K axes). Over the
random subspaces its mean is ∇L_σ, the gradient of L averaged over the ball of radius σ around Θ
(E[q qᵀ] = I/n, and (n/2σ) E[(L(Θ+σq) − L(Θ−σq)) q] = ∇L_σ for q uniform on the sphere): the
differences add what the steps contribute, and the reverse-mode term is a control variate that
removes most of the variance where L is smooth. K = n is central differences in a random basis
(the reverse-mode term cancels); K < n trades variance for rollouts. Cost: one gradient rollout
and 2K forward rollouts (forward ≈ ¼ of a gradient rollout on the CPU). Θ ± σ q is clipped to
[−1, 1].
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field

from celebi.config_io import ConfigModel
from celebi.sim.batch import batch_size
from celebi.tasks.environment import EnvironmentSample
from celebi.tasks.rollout import RolloutResult, expected_rollout, rollout_many
from celebi.tasks.task import Task


class GradientEstimator(ConfigModel):
    """How dL/dΘ is estimated (see the module docstring)."""

    method: Literal["exact", "smoothed"] = "exact"
    sigma: float = Field(0.05, gt=0.0, le=0.5)
    directions: int = Field(2, ge=1, le=16)

    def rollouts(self, n_params: int) -> tuple[int, int]:
        """(gradient rollouts, forward rollouts) one estimate costs."""
        return (1, 0) if self.method == "exact" else (1, 2 * min(self.directions, n_params))


@dataclass(frozen=True)
class GradientEstimate:
    """The rollout at Θ (its loss, features, ...), the estimated dL/dΘ, and the forward rollouts the
    estimate took besides the gradient rollout of each draw."""

    result: RolloutResult
    grad: np.ndarray
    exact: np.ndarray
    forward_rollouts: int


def random_subspace(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """k orthonormal directions (k, n), uniformly random (QR of a Gaussian matrix, signs fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(n, n)))
    q = q * np.sign(np.diag(r))
    return q.T[:k]


def estimate_gradient(
    task: Task,
    theta,
    sim,
    estimator: GradientEstimator,
    rng: np.random.Generator,
    envs: Sequence[EnvironmentSample | None] = (None,),
    starts: Sequence[np.ndarray] | None = None,
) -> GradientEstimate:
    """dL/dΘ at ``theta`` by ``estimator`` for the loss of the mean height map over the draws
    ``envs`` (one draw: a single rollout; ``starts``: their start soils instead of the task's);
    ``rng`` draws the smoothed estimator's directions."""
    result = expected_rollout(task, theta, envs, sim=sim, with_grad=True, starts=starts)
    draws = result.samplings
    exact = np.asarray(result.grad_theta, dtype=float)
    extra = result.untaped_forwards  # the mean map's gradient may run each draw forward first
    if estimator.method == "exact":
        return GradientEstimate(result, exact, exact, extra)
    theta = np.asarray(result.theta, dtype=float)
    n = theta.size
    k = min(estimator.directions, n)
    s = estimator.sigma
    correction = np.zeros(n)
    directions = list(random_subspace(n, k, rng))
    if batch_size(sim) > 1 and len(envs) == 1:  # the 2k probes in batches, one draw each
        probes = [np.clip(theta + sign * s * q, -1.0, 1.0) for q in directions for sign in (1.0, -1.0)]
        per = None if starts is None else list(starts) * len(probes)
        results = rollout_many(task, probes, list(envs) * len(probes), sim=sim, starts=per)
        losses = [r.loss for r in results]
        pairs = zip(losses[0::2], losses[1::2], strict=True)
    else:
        def loss(t):
            return expected_rollout(task, np.clip(t, -1.0, 1.0), envs, sim=sim, starts=starts).loss

        pairs = ((loss(theta + s * q), loss(theta - s * q)) for q in directions)
    for q, (up, down) in zip(directions, pairs, strict=True):
        correction += ((up - down) / (2 * s) - exact @ q) * q
    return GradientEstimate(result, exact + (n / k) * correction, exact, extra + 2 * k * draws)
