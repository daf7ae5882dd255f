"""Several CPU threads give the one-thread answer, to rounding: the atomic-free scatters (P2G and
the gather's adjoint) hand whole slabs to threads, alternate slabs at a time, so no two threads
ever write one node (`MPMKernels.slab_at`). A race would show as differences far above rounding.

The threaded run is a spawned process of its own, with a fresh Taichi runtime: switching a test
worker's runtime to several threads would re-initialise Taichi under the other tests' simulators.
On a one-core machine both runs use one thread and the test shows nothing.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp

import numpy as np

from .conftest import make_sim, tiny_scene


def push_into_the_soil(deterministic: bool) -> tuple[np.ndarray, np.ndarray, int]:
    """Final positions and control gradient of a 3-step push into unsettled soil (contact, scatter
    and adjoint all busy), and the number of threads the slabs were dealt to."""
    scene = tiny_scene(
        soil={"settle_steps": 0, "box_max": [0.08, 0.04, 0.04]}, tool={"position": [0.025, 0.02, 0.03]}
    )
    u = np.zeros((3, 6))
    u[:, 0], u[:, 2] = 0.0008, -0.0004
    sim = make_sim(scene, deterministic=deterministic)
    try:
        readout = np.random.default_rng(0).normal(size=(sim.n_particles, 3))
        x = sim.run(u, requires_grad=True).x
        return x, sim.backward(grad_x=readout).controls, sim.k.slab_threads
    finally:
        sim.close()


def test_threads_scatter_whole_slabs_and_agree_with_one_thread():
    x1, g1, t1 = push_into_the_soil(deterministic=True)
    with cf.ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn")) as pool:
        xn, gn, tn = pool.submit(push_into_the_soil, False).result()
    assert t1 == 1
    assert np.abs(xn - x1).max() < 1e-12, f"positions: a race between {tn} threads"
    np.testing.assert_allclose(gn, g1, rtol=1e-8, atol=1e-12 * np.abs(g1).max())
