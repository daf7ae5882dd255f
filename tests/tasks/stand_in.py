"""A stand-in simulator with a smooth, known map and an exact adjoint (no Taichi).

It moves every particle with the tool's translation scaled by its distance-weighted reach, so
tests can check Celebi's own chain — skill Jacobian, height-map VJP, L1 gradient, the gradient
estimators — independently of the MPM solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class _State:
    x: np.ndarray


@dataclass
class _Grads:
    controls: np.ndarray


class ShiftSim:
    """x_T = x_0 + a ⊙ Σ_t U_t[:3], with a per-particle gain a ∈ (0, 1] (soil near the top moves most)."""

    scene = None  # no scene: no resolution, so no measured floor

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


class StairSim(ShiftSim):
    """ShiftSim whose soil climbs a staircase the other way: between steps it follows the tool at
    half its motion, at every ``step_m`` of motion it falls back by 1.5 steps — on average it moves
    against the tool, like a loss that rises between the bifurcations of granular flow and drops at
    each. The adjoint, like reverse mode, sees only the slope between the steps:
    x_T = x_0 + a ⊙ (½ s − 1.5 step·floor(s/step)), s = Σ_t U_t[:3]."""

    def __init__(self, x0: np.ndarray, step_m: float = 0.002) -> None:
        super().__init__(x0)
        self.step_m = step_m

    def run(self, controls, requires_grad=False) -> _State:
        self.T = len(controls)
        s = np.asarray(controls)[:, :3].sum(0)
        return _State(self.start + self.gain * (0.5 * s - 1.5 * self.step_m * np.floor(s / self.step_m)))

    def backward(self, grad_x, grad_v=None) -> _Grads:
        g = super().backward(grad_x)
        g.controls[:, :3] *= 0.5
        return g
