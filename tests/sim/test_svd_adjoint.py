"""The hand-written SVD adjoint: for F = U Σ Vᵀ rebuilt from its factors, dL/dF must equal the seed."""

from __future__ import annotations

import numpy as np

from .conftest import make_sim, tiny_scene


def test_svd_adjoint_recovers_the_identity_map():
    sim = make_sim(tiny_scene())
    try:
        k, n = sim.k, sim.n_particles
        rng = np.random.default_rng(3)
        F = np.eye(3) + 0.05 * rng.normal(size=(n, 3, 3))
        F[:5] = np.diag([1.0, 1.0 + 1e-7, 0.99])  # nearly equal singular values: the hard case
        k.F.from_numpy(np.stack([F, F]))
        k.C.fill(0.0)  # so that the trial F_tmp = (I + Δt C) F is F itself
        k.substep(0, 0)  # stores the SVD of F_tmp
        U, V, s = k.U.to_numpy(), k.V.to_numpy(), k.sig.to_numpy()
        np.testing.assert_allclose(U @ (s[:, :, None] * np.swapaxes(V, 1, 2)), F, atol=1e-10)
        G = rng.normal(size=(n, 3, 3))
        S = s[:, :, None] * np.eye(3)
        # L = <G, U Σ Vᵀ>: seeds for U, Σ and V
        k.U.grad.from_numpy(G @ V @ S)
        k.V.grad.from_numpy(np.swapaxes(G, 1, 2) @ U @ S)
        k.sig.grad.from_numpy(np.einsum("nii->ni", np.swapaxes(U, 1, 2) @ G @ V))
        k.F.grad.fill(0.0)
        k.trial_F_adjoint(0, 0)
        g_F = k.F.grad.to_numpy()[0]
        np.testing.assert_allclose(g_F[5:], G[5:], atol=1e-8)
        np.testing.assert_allclose(g_F[:5], G[:5], atol=1e-5)
    finally:
        sim.close()
