"""Container walls on the grid: sticky, slip and Coulomb friction act as their names say."""

from __future__ import annotations

import numpy as np
import pytest

from .conftest import make_sim, tiny_scene

V_IN = np.array([0.3, -0.1, -0.2])  # m/s at a floor node: into the floor, sliding along x and y


def floor_node_velocity(boundary: str, friction: float = 0.5) -> np.ndarray:
    """Grid velocity that `grid_op` gives a loaded floor node moving at V_IN (tool far away)."""
    sim = make_sim(
        tiny_scene(
            container={"boundary": boundary, "friction": friction}, tool={"position": [0.07, 0.035, 0.055]}
        )
    )
    try:
        k = sim.k
        tool = np.zeros((k.n_sub + 1, 3))
        tool[:] = sim.scene.tool.position
        k.tool_p.from_numpy(tool)
        k.tool_R.from_numpy(np.broadcast_to(np.eye(3), (k.n_sub + 1, 3, 3)).copy())
        k.clear_grid()
        node = (3 + 2, 3 + 2, 3)  # x = y = 2 cm, z = 0: on the floor (3 padding cells)
        k.grid_m[node] = 1.0
        k.grid_mv[node] = V_IN + np.array([0.0, 0.0, k.dt * k.gravity])  # cancel this substep's gravity
        k.set_substep_pose(0)
        k.grid_op()
        return k.grid_v[node].to_numpy()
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
