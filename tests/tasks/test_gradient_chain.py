"""dL/dΘ through `rollout_with_grad` against finite differences, with a stand-in simulator.

The stand-in moves every particle with the tool's translation scaled by its distance-weighted
reach (a smooth, known map with an exact adjoint), so the test checks Celebi's own chain —
skill Jacobian, height-map VJP, L1 gradient — independently of the MPM solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from celebi.perception import particles_from_height_map
from celebi.tasks import Task, rollout, rollout_with_grad


@dataclass
class _State:
    x: np.ndarray


@dataclass
class _Grads:
    controls: np.ndarray


class ShiftSim:
    """x_T = x_0 + a ⊙ Σ_t U_t[:3], with a per-particle gain a ∈ (0, 1] (soil near the top moves most)."""

    def __init__(self, x0: np.ndarray) -> None:
        self.x0 = x0
        self.gain = np.clip(x0[:, 2:3] / x0[:, 2].max(), 0.05, 1.0) ** 4

    def reset(self, particles=None, tool_pose=None) -> None:
        self.start = self.x0 if particles is None else np.asarray(particles, float)

    def run(self, controls, requires_grad=False) -> _State:
        self.T = len(controls)
        return _State(self.start + self.gain * np.asarray(controls)[:, :3].sum(0))

    def backward(self, grad_x, grad_v=None) -> _Grads:
        g = np.zeros((self.T, 6))
        g[:, :3] = (self.gain * grad_x).sum(0)
        return _Grads(g)


def test_dloss_dtheta_matches_finite_differences():
    task = Task.load("excavate-1")
    x0 = particles_from_height_map(np.full(task.grid.shape, 0.05), task.grid, seed=3)
    sim = ShiftSim(x0)
    theta = np.array([0.2, -0.4, 0.13, 0.3, -0.2])  # away from rounding jumps of the step counts
    res = rollout_with_grad(task, theta, sim=sim)
    eps = 1e-5
    fd = []
    for n in range(5):
        e = np.eye(5)[n] * eps
        lp, lm = rollout(task, theta + e, sim=sim), rollout(task, theta - e, sim=sim)
        assert lp.controls.steps == lm.controls.steps == res.controls.steps
        fd.append((lp.loss - lm.loss) / (2 * eps))
    assert np.abs(res.grad_theta).max() > 1e-4
    np.testing.assert_allclose(res.grad_theta, fd, rtol=1e-3, atol=1e-3 * np.abs(fd).max())
