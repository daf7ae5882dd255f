"""Sleeping particles (`solver.sleep`): soil that stayed at rest through a simulated step, away from
the tool and from moving soil, is frozen and costs nothing; the outcome stays that of a full
simulation within a stated tolerance (a released column still collapses: tests/sim/test_tool.py).
Forward only (no adjoint yet)."""

from __future__ import annotations

import numpy as np
import pytest

from .conftest import make_sim, surface_heights
from .test_tool import SIZE, moves, trench_scene

# The stated tolerance: a sleeping dig's surface (highest particle per 1 cm cell) differs from the full
# simulation's by under 0.05 dx on average and nowhere by more than a quarter of dx (measured: 0.2 mm
# and 1.6 mm, the largest at the pile's edge, where a grain rolls or not).
MEAN_TOL = 5e-4  # m
MAX_TOL = 2.5e-3  # m


DIG = [moves([0, 0, -1], 0.025), moves([1, 0, 0], 0.05), moves([0, 0, 1], 0.03), np.zeros((30, 6))]


@pytest.fixture(scope="module")
def sleeping():
    sim = make_sim(trench_scene(True))
    yield sim
    sim.close()


@pytest.fixture(scope="module")
def digs(sleeping):
    """Insert, push 5 cm, lift, let settle: without sleeping, with it, and with it kept 3 more cells
    from the tool ("margin")."""
    out = {}
    full = make_sim(trench_scene(False))
    margin = make_sim(trench_scene(True, sleep_margin_cells=3.0))
    try:
        for sleep, sim in ((False, full), (True, sleeping), ("margin", margin)):
            sim.reset()
            x0 = sim.particles()
            awake = simulated = 0
            for u in DIG:
                state = sim.run(u)
                awake += sim.stats.awake_particle_steps
                simulated += sim.stats.simulated_steps
            out[sleep] = dict(x0=x0, x=state.x, awake=awake, simulated=simulated, n=sim.n_particles)
    finally:
        full.close()
        margin.close()
    return out


def test_a_dig_with_sleeping_particles_matches_full_simulation(digs):
    h = {sleep: surface_heights(d["x"], SIZE[:2], 0.01) for sleep, d in digs.items()}
    dh = np.abs(h[True] - h[False])
    assert dh.mean() < MEAN_TOL and dh.max() < MAX_TOL, (
        f"sleeping changed the dug surface by {dh.mean() * 1e3:.3f} mm on average, "
        f"{dh.max() * 1e3:.2f} mm at most"
    )
    h0 = surface_heights(digs[False]["x0"], SIZE[:2], 0.01)
    assert np.abs(h[False] - h0).max() > 0.01, "the dig itself must change the surface by centimetres"


def test_sleeping_skips_most_of_the_particle_work_of_a_dig(digs):
    full, sleep = digs[False], digs[True]
    assert full["awake"] == full["n"] * full["simulated"], "without sleeping every particle is simulated"
    assert sleep["awake"] < 0.75 * full["awake"], (
        f"sleeping simulated {sleep['awake']} of {full['awake']} particle-steps"
    )


def test_a_sleep_margin_keeps_more_soil_near_the_tool_awake(digs):
    """`solver.sleep_margin_cells` keeps the soil beside the tool awake: more particle-steps are
    simulated, and the dug surface stays as close to the full simulation's on average (on this small
    dig a single grain at the pile's edge decides the largest difference either way; the accuracy
    gained on a whole excavation is measured in docs/simulator.md)."""
    assert digs["margin"]["awake"] > digs[True]["awake"], "the margin must keep more particles awake"
    h_full = surface_heights(digs[False]["x"], SIZE[:2], 0.01)
    dh = np.abs(surface_heights(digs["margin"]["x"], SIZE[:2], 0.01) - h_full)
    assert dh.mean() < MEAN_TOL, f"{dh.mean() * 1e3:.3f} mm on average"


def test_a_recorded_run_with_sleeping_particles_is_refused(sleeping):
    """Sleeping particles have no adjoint yet: a gradient run says so instead of differentiating a
    different simulation."""
    from celebi.errors import ConfigError

    sleeping.reset()
    with pytest.raises(ConfigError, match="solver.sleep"):
        sleeping.run(np.zeros((1, 6)), requires_grad=True)
