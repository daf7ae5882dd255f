"""Sleeping particles (`solver.sleep`): soil that stayed at rest through a simulated step, away from
the tool and from moving soil, is frozen and costs nothing; the outcome stays that of a full
simulation within a stated tolerance (a released column still collapses: tests/sim/test_tool.py),
and gradients go through them."""

from __future__ import annotations

import numpy as np
import pytest

from .conftest import make_sim, surface_heights, tiny_scene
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


def pushed_soil(tape_memory_mb: float):
    """A 12 cm long bed pushed and tilted at one end for 5 steps, the far end asleep (float64), its
    linear readout c and the loss L = Σ c·x_T. ``tape_memory_mb = 0``: every step is replayed."""
    sim = make_sim(
        tiny_scene(
            container={"size": [0.12, 0.04, 0.05]},
            soil={"box_max": [0.12, 0.04, 0.03], "particles_per_cell": 4},
            tool={"position": [0.025, 0.02, 0.025]},
            solver={"sleep": True, "replay_window": 10, "tape_memory_mb": tape_memory_mb},
        )
    )
    u = np.zeros((5, 6))
    u[:, 0] = 0.0004  # 4 cm/s along x
    u[:, 4] = 0.005  # tilting about the blade's width axis
    c = np.random.default_rng(0).normal(size=(sim.n_particles, 3))
    return sim, u, c


@pytest.fixture(scope="module")
def sleeping_gradients():
    """The gradient of the pushed bed reversed from the tape and replayed from checkpoints."""
    runs = {path: pushed_soil(budget) for path, budget in (("kept", 1024.0), ("replayed", 0.0))}
    try:
        out = {}
        for path, (sim, u, c) in runs.items():
            sim.reset()
            sim.run(u, requires_grad=True)
            asleep = {step: int(mask.sum()) for step, mask in sim._tape.asleep.items()}
            out[path] = dict(grads=sim.backward(grad_x=c), asleep=asleep, sim=sim, u=u, c=c)
        yield out
    finally:
        for sim, _, _ in runs.values():
            sim.close()


def test_gradients_through_sleeping_particles_match_finite_differences(sleeping_gradients):
    """Sleeping particles have an adjoint: the identity of their frozen state, and that of the share of
    the grid they scatter once per step (`MPMKernels.refresh_sleep_grad`). Soil falls asleep and wakes
    during the run (measured: 277, 176, 176, 210, 210 of 570 asleep per step), so the controls reach the
    loss through particles that moved, slept and moved; without the share's adjoint the differences
    below are off by 7-100 %, with it by under 0.1 %."""
    run = sleeping_gradients["replayed"]
    sim, u, c, g = run["sim"], run["u"], run["c"], run["grads"].controls
    assert len(run["asleep"]) == len(u) and 0 < min(run["asleep"].values()) < sim.n_particles

    def loss(controls) -> float:
        sim.reset()
        return float((c * sim.run(controls).x).sum())

    h = 1e-6
    for step, j in ((0, 0), (2, 0), (1, 2), (4, 2), (3, 4)):
        up, down = u.copy(), u.copy()
        up[step, j] += h
        down[step, j] -= h
        fd = (loss(up) - loss(down)) / (2 * h)
        assert g[step, j] == pytest.approx(fd, rel=0.01), (step, j)


def test_kept_and_replayed_steps_with_sleeping_particles_reverse_alike(sleeping_gradients):
    """A replayed step recomputes the sleeping share from its start state; a kept step reads its rows."""
    kept, replayed = sleeping_gradients["kept"], sleeping_gradients["replayed"]
    assert kept["asleep"] == replayed["asleep"]
    np.testing.assert_allclose(kept["grads"].controls, replayed["grads"].controls, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(kept["grads"].initial_x, replayed["grads"].initial_x, rtol=1e-9, atol=1e-12)
