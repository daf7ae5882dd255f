"""`celebi.sim.kernel_pool`: a closed simulator's compiled kernels serve the next simulator of its
layout, which must then behave exactly like a fresh one."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.errors import SimulationError
from celebi.sim import kernel_pool
from celebi.sim.config import with_overrides

from .conftest import RUNTIME, make_sim, tiny_scene


def test_the_next_simulator_of_a_layout_takes_the_closed_ones_kernels_and_gives_the_same_gradient():
    scene = tiny_scene(soil={"settle_steps": 2}, tool={"position": [0.025, 0.02, 0.02]})
    u = np.zeros((2, 6))
    u[:, 0] = 0.0008
    seed = np.random.default_rng(0).normal(size=(1, 3))

    def run_and_backward(sim):
        x = sim.run(u, requires_grad=True).x
        return x, sim.backward(grad_x=np.broadcast_to(seed, x.shape)).controls

    first = make_sim(scene)
    kernels = first.k
    x1, g1 = run_and_backward(first)
    first.close()
    with pytest.raises(SimulationError, match="closed"):
        first.run(u)
    # another tool pose is not another layout: the pose is set at run time
    second = make_sim(with_overrides(scene, tool={"position": [0.03, 0.02, 0.02]}))
    try:
        assert second.k is kernels
        second.run(u)
    finally:
        second.close()
    third = make_sim(scene)
    try:
        assert third.k is kernels
        x3, g3 = run_and_backward(third)  # the fields' leftovers from two simulators must not show
    finally:
        third.close()
    np.testing.assert_array_equal(x3, x1)
    np.testing.assert_array_equal(g3, g1)


def test_the_layout_key_holds_what_the_kernels_compile_in_and_nothing_else():
    scene = tiny_scene()
    precision = RUNTIME["precision"]
    key = kernel_pool.layout_key(scene, 800, precision, 0)
    same = {
        "tool": {"position": [0.03, 0.02, 0.05], "rotvec": [0.0, 0.1, 0.0], "friction": 0.3},
        "container": {"friction": 0.2, "floor_friction": 0.9},  # run-time fields (`Simulator.set_friction`)
        "soil": {"seed": 7},
        "solver": {"checkpoint_every": 3, "tape_memory_mb": 0.0, "free_air_skip": True},
    }
    for section, values in same.items():
        assert kernel_pool.layout_key(with_overrides(scene, **{section: values}), 800, precision, 0) == key
    different = {
        "grid": {"dx": 0.008},
        "time": {"substeps": 25},
        "solver": {"replay_window": 5},
        "material": {"friction_angle_deg": 35.0},
        "container": {"boundary": "slip"},
    }
    for section, values in different.items():
        assert kernel_pool.layout_key(with_overrides(scene, **{section: values}), 800, precision, 0) != key
    assert kernel_pool.layout_key(scene, 801, precision, 0) != key
    assert kernel_pool.layout_key(scene, 800, precision, 1) != key
