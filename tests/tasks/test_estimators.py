"""The gradient estimators on stand-in simulators: exact where the loss is smooth, and the smoothed
estimator recovering the average slope of a staircase that reverse mode cannot see."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.perception import particles_from_height_map
from celebi.tasks import Task, rollout, rollout_with_grad
from celebi.tasks.estimators import GradientEstimator, estimate_gradient, random_subspace

from .stand_in import ShiftSim, StairSim

THETA = np.array([0.2, -0.4, 0.13, 0.3, -0.2])


@pytest.fixture(scope="module")
def task_and_soil():
    task = Task.load("excavate-1")
    return task, particles_from_height_map(np.full(task.grid.shape, 0.05), task.grid, seed=3)


def cosine(a, b) -> float:
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))


def test_random_subspaces_are_orthonormal_and_cover_every_direction():
    rng = np.random.default_rng(0)
    q = random_subspace(5, 3, rng)
    np.testing.assert_allclose(q @ q.T, np.eye(3), atol=1e-12)
    mean = sum(p.T @ p for p in (random_subspace(5, 2, rng) for _ in range(4000))) / 4000
    np.testing.assert_allclose(mean, 2 / 5 * np.eye(5), atol=0.02)  # E[Σ q qᵀ] = (K/n) I


def test_the_exact_estimator_is_reverse_mode(task_and_soil):
    task, x0 = task_and_soil
    est = estimate_gradient(task, THETA, ShiftSim(x0), GradientEstimator(), np.random.default_rng(0))
    np.testing.assert_array_equal(est.grad, rollout_with_grad(task, THETA, sim=ShiftSim(x0)).grad_theta)
    assert est.forward_rollouts == 0


def test_smoothed_with_every_direction_agrees_with_reverse_mode_on_a_smooth_loss(task_and_soil):
    task, x0 = task_and_soil
    # σ: µm of tool motion. The stand-in slides its top layer over the rest, and where that one-layer
    # sheet's edge thins out, the surface's highest crossing drops to the soil below it (a camera
    # would see the same): at 1e-4 one of the five directions already meets such an edge.
    smoothed = GradientEstimator(method="smoothed", sigma=1e-5, directions=5)
    est = estimate_gradient(task, THETA, ShiftSim(x0), smoothed, np.random.default_rng(1))
    assert est.forward_rollouts == 10
    np.testing.assert_allclose(est.grad, est.exact, rtol=0.02, atol=0.02 * np.abs(est.exact).max())


def test_on_a_staircase_the_smoothed_estimator_finds_the_slope_reverse_mode_misses(task_and_soil):
    task, x0 = task_and_soil
    sim = StairSim(x0)
    eps = 0.05  # the average slope over ±eps, what an optimiser stepping at that scale meets
    loss = lambda theta: rollout(task, theta, sim=sim).loss  # noqa: E731
    macro = np.array([(loss(THETA + eps * e) - loss(THETA - eps * e)) / (2 * eps) for e in np.eye(5)])
    smoothed = GradientEstimator(method="smoothed", sigma=eps, directions=2)
    rng = np.random.default_rng(2)
    draws = [estimate_gradient(task, THETA, sim, smoothed, rng) for _ in range(40)]
    mean = np.mean([d.grad for d in draws], axis=0)
    assert cosine(draws[0].exact, macro) < -0.5, "reverse mode sees only the slope between the steps"
    assert cosine(mean, macro) > 0.75, f"mean smoothed {mean} vs macro slope {macro}"
    assert np.median([cosine(d.grad, macro) for d in draws]) > 0.3
