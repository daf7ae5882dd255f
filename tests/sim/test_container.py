"""Container walls on the grid: sticky, slip and Coulomb friction act as their names say."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.sim import Simulator
from celebi.sim.kernels import GRID_PAD

from .conftest import make_sim, tiny_scene

V_IN = np.array([0.3, -0.1, -0.2])  # m/s at a floor node: into the floor, sliding along x and y


def node_velocity(sim, node: tuple[int, int, int], v_in: np.ndarray) -> np.ndarray:
    """Grid velocity that the grid update gives a loaded node moving at ``v_in`` (no tool contact)."""
    k = sim.k
    k.grid_m.fill(0.0)
    k.grid_mv.fill(0.0)
    k.node_near.fill(0)  # no node is listed as touching the tool
    k.n_near.fill(0)  # ... nor in the list grid_velocity computes contacts for
    k.grid_m[node] = 1.0
    k.grid_mv[node] = v_in + np.array([0.0, 0.0, k.dt * k.gravity])  # cancel this substep's gravity
    k.grid_velocity()
    return k.grid_v[node].to_numpy()


def floor_node_velocity(boundary: str, friction: float = 0.5) -> np.ndarray:
    """The grid velocity of a floor node moving at V_IN."""
    sim = make_sim(tiny_scene(container={"boundary": boundary, "friction": friction}))
    try:
        return node_velocity(sim, (GRID_PAD + 2, GRID_PAD + 2, GRID_PAD), V_IN)  # x = y = 2 cm, z = 0
    finally:
        sim.close()


def test_sticky_floor_stops_the_node():
    np.testing.assert_allclose(floor_node_velocity("sticky"), 0.0, atol=1e-12)


def test_slip_floor_removes_only_the_normal_component():
    np.testing.assert_allclose(floor_node_velocity("slip"), [0.3, -0.1, 0.0], atol=1e-12)


@pytest.mark.parametrize("mu", [0.5, 5.0])
def test_friction_floor_slows_sliding_by_mu_times_normal_speed(mu):
    v = floor_node_velocity("friction", mu)
    assert v[2] == pytest.approx(0.0, abs=1e-12)
    vt = np.linalg.norm(V_IN[:2])
    expected = max(0.0, vt - mu * abs(V_IN[2])) / vt * V_IN[:2]  # Coulomb: |Δv_t| ≤ μ |v_n|, then stick
    np.testing.assert_allclose(v[:2], expected, atol=1e-12)


def test_far_walls_hold_in_float32():
    """The nodes on the walls at x = size (and y, and the lid) are wall nodes in float32 too, where
    origin + I·dx falls a rounding error short of the wall (0.06 m → 0.059999995)."""
    scene = tiny_scene(container={"boundary": "slip"}, soil={"settle_steps": 0})
    sim = Simulator(scene, arch="cpu", precision="f32", deterministic=True)  # one build: one compile
    try:
        for axis in range(3):
            node = [GRID_PAD + 2, GRID_PAD + 2, GRID_PAD + 2]
            node[axis] = GRID_PAD + round(scene.container.size[axis] / scene.grid.dx)  # on the far wall
            v_out = np.array([0.1, 0.1, 0.1])
            v_out[axis] = 0.3  # outward
            v = node_velocity(sim, tuple(node), v_out)
            assert v[axis] == pytest.approx(0.0, abs=1e-6), (
                f"the wall at {'xyz'[axis]} = size lets the node out: {v}"
            )
            others = [a for a in range(3) if a != axis]
            np.testing.assert_allclose(v[others], v_out[others], atol=1e-6)
    finally:
        sim.close()
