"""The shovel: local effect on the surface, no penetration, containment, free-air steps."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.sim import scene_from_dict

from .conftest import make_sim, surface_heights

SIZE = (0.16, 0.08, 0.06)
SPEED = 0.1  # m/s
DT = 0.01


def moves(direction, distance: float) -> np.ndarray:
    steps = int(round(distance / (SPEED * DT)))
    row = np.zeros(6)
    row[:3] = np.asarray(direction, float) * SPEED * DT
    return np.tile(row, (steps, 1))


def trench_scene(sleep: bool = False, sleep_margin_cells: float = 0.0):
    """16 × 8 cm of 3 cm deep soil and a 3 cm wide blade above it (free-air skipping on)."""
    return scene_from_dict(
        {
            "container": {"size": list(SIZE)},
            "soil": {"box_min": [0, 0, 0], "box_max": [SIZE[0], SIZE[1], 0.03], "particles_per_cell": 4},
            "tool": {
                "position": [0.03, 0.04, 0.04],
                "blade_width": 0.03,
                "blade_length": 0.04,
                "wall_height": 0.01,
            },
            "solver": {"free_air_skip": True, "sleep": sleep, "sleep_margin_cells": sleep_margin_cells},
        }
    )


@pytest.fixture(scope="module")
def trench():
    """Insert the blade 1.5 cm, push it 5 cm along x, lift it, let the soil settle."""
    sim = make_sim(trench_scene())
    x0 = sim.particles()
    inserted = sim.run(np.vstack([moves([0, 0, -1], 0.025), moves([1, 0, 0], 0.05)]))
    pose = inserted.tool_pose
    lifted = sim.run(moves([0, 0, 1], 0.03))
    settled = sim.run(np.zeros((30, 6)))
    yield dict(sim=sim, x0=x0, inserted=inserted, pose=pose, lifted=lifted, settled=settled)
    sim.close()


def test_no_particle_inside_the_tool(trench):
    sim, state, pose = trench["sim"], trench["inserted"], trench["pose"]
    local = (state.x - np.array(pose.position)) @ pose.rotation  # container → tool frame
    assert sim.k.geometry.sdf_numpy(local).min() >= -1e-6, "particles must be pushed out of the solid"


def test_surface_changes_where_the_tool_passed_and_nowhere_far(trench):
    cell = 0.01
    h0 = surface_heights(trench["x0"], SIZE[:2], cell)
    h1 = surface_heights(trench["settled"].x, SIZE[:2], cell)
    dh = h1 - h0
    swept = dh[3:7, 3:5]  # x 3–7 cm, y 3–5 cm: behind the blade's final position, inside its width
    assert swept.mean() < -0.008, f"the trench must be deeper than 8 mm, got {swept.mean() * 1000:.1f} mm"
    assert dh[7:12, 2:6].mean() > 0.003, "the pushed soil must pile up in front of the blade"
    far = dh[14:, :]  # beyond 14 cm: more than 3 cm past the pile
    assert np.abs(far).max() < 0.001, f"far soil moved by {np.abs(far).max() * 1000:.2f} mm"


def test_no_particle_leaves_the_container(trench):
    for key in ("inserted", "lifted", "settled"):
        x = trench[key].x
        assert np.all(x >= 0.0) and np.all(x <= np.array(SIZE)), f"a particle left the container ({key})"


def test_free_air_steps_leave_resting_soil_exactly_as_it_was(trench):
    sim = trench["sim"]
    sim.run(moves([0, 0, 1], 0.04))  # clear the pile by more than the free-air margin (3 cells)
    before = sim.particles()
    sim.run(moves([-1, 0, 0], 0.03))  # the tool travels back high above the soil
    assert sim.stats.skipped_steps == sim.stats.steps == 30
    np.testing.assert_array_equal(sim.particles(), before)


def test_free_air_skip_agrees_with_full_simulation():
    scene = scene_from_dict(
        {
            "container": {"size": [0.08, 0.04, 0.08]},
            "soil": {"box_min": [0, 0, 0], "box_max": [0.08, 0.04, 0.03], "particles_per_cell": 4},
            "tool": {
                "position": [0.02, 0.02, 0.07],
                "blade_width": 0.02,
                "blade_length": 0.04,
                "wall_height": 0.0,
            },
        }
    )
    lift = moves([1, 0, 0], 0.03)
    results = {}
    for skip in (True, False):
        from celebi.sim import with_overrides

        sim = make_sim(with_overrides(scene, solver={"free_air_skip": skip}))
        try:
            sim.run(lift)
            results[skip] = (sim.particles(), sim.stats.skipped_steps)
        finally:
            sim.close()
    assert results[True][1] == len(lift) and results[False][1] == 0
    # settled soil is an equilibrium: simulating the free-air steps moves it by well under a micrometre
    assert np.abs(results[True][0] - results[False][0]).max() < 2e-6, "skipping must not change the outcome"


def test_unsettled_soil_is_never_frozen_as_at_rest():
    """A column released at t = 0 (not settled: v = 0 but no equilibrium) with the tool parked far
    above: free-air skipping must simulate it exactly as a full simulation does, and it falls; with
    sleeping particles (`solver.sleep`) no particle sleeps on the first step, and it falls too."""
    from celebi.sim import with_overrides

    scene = scene_from_dict(
        {
            "container": {"size": [0.08, 0.04, 0.08]},
            "soil": {"box_min": [0.03, 0.01, 0.0], "box_max": [0.05, 0.03, 0.04], "particles_per_cell": 4,
                     "settle_steps": 0},
            "tool": {"position": [0.02, 0.02, 0.075], "blade_width": 0.02, "blade_length": 0.04,
                     "wall_height": 0.0},
        }
    )
    configs = {"skip": {"free_air_skip": True}, "full": {"free_air_skip": False}, "sleep": {"sleep": True}}
    results = {}
    for name, solver in configs.items():
        sim = make_sim(with_overrides(scene, solver=solver))
        try:
            x0 = sim.particles()
            first = sim.run(np.zeros((1, 6))).x
            assert sim.stats.skipped_steps == 0, "soil at v = 0 that is not in equilibrium must be simulated"
            assert sim.stats.awake_particle_steps == sim.n_particles, "unsettled soil must not sleep"
            assert np.abs(first - x0).max() > 1e-4, "unsettled soil under gravity must move on its first step"
            results[name] = (sim.run(np.zeros((29, 6))).x, x0)
        finally:
            sim.close()
    np.testing.assert_array_equal(results["skip"][0], results["full"][0])
    for name, (x, x0) in results.items():
        assert x[:, 2].max() < x0[:, 2].max() - 0.01, f"{name}: the column must collapse by > 1 cm in 0.3 s"
