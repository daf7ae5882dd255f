"""Hand-written adjoints in isolation: the SVD (dL/dF of F = U Σ Vᵀ rebuilt from its factors must equal
the seed) and one whole substep (every hand-written piece — trial F, SVD, the stress update's
assembly, P2G, G2P, advection — with Taichi's derived material, grid and contact adjoints between
them) against central finite differences of that substep."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.geometry import Pose

from .conftest import make_sim, tiny_scene

FIELDS = ("x", "v", "C", "F", "Jp")


@pytest.fixture(scope="module")
def sim():
    sim = make_sim(tiny_scene())
    yield sim
    sim.close()


def test_the_svd_of_the_trial_F_is_exact_orthogonal_and_has_the_singular_values(sim):
    """`celebi.sim.svd` (Jacobi on FᵀF, U = F V Σ⁻¹) on rotated stretches, nearly isotropic ones
    (resting sand: the ill-conditioned case for the eigenvectors) and exact rotations."""
    from scipy.spatial.transform import Rotation

    k, n = sim.k, sim.n_particles
    rng = np.random.default_rng(5)
    stretch = np.exp(0.1 * rng.normal(size=(n, 3)))
    stretch[: n // 3] = 1.0 + 1e-6 * rng.normal(size=(n // 3, 3))
    stretch[n // 3 : n // 3 + 10] = 1.0
    R1, R2 = (Rotation.random(n, random_state=seed).as_matrix() for seed in (1, 2))
    F = np.einsum("nij,nj,nkj->nik", R1, stretch, R2)
    k.F.from_numpy(np.stack([F, F]))
    k.C.fill(0.0)
    k.substep(0, 0)
    U, V, s = k.U.to_numpy(), k.V.to_numpy(), k.sig.to_numpy()
    np.testing.assert_allclose(U @ (s[:, :, None] * np.swapaxes(V, 1, 2)), F, atol=1e-12)
    for Q in (U, V):
        np.testing.assert_allclose(np.swapaxes(Q, 1, 2) @ Q, np.broadcast_to(np.eye(3), Q.shape), atol=1e-10)
    assert np.all(np.linalg.det(V) > 0.0)
    np.testing.assert_allclose(np.sort(s, axis=1)[:, ::-1], np.linalg.svd(F, compute_uv=False), atol=1e-12)


def test_a_warm_started_svd_is_as_exact_and_a_window_start_ignores_the_last_v(sim):
    """Within a replay window the Jacobi iteration starts from the particle's last V: from any
    rotation the result must be the SVD all the same. A window's first substep must not read V at
    all (the replay of a window starts from the state alone), so stale V gives the same result."""
    from scipy.spatial.transform import Rotation

    k, n = sim.k, sim.n_particles
    rng = np.random.default_rng(8)
    R1, R2 = (Rotation.random(n, random_state=seed).as_matrix() for seed in (3, 4))
    F = np.einsum("nij,nj,nkj->nik", R1, np.exp(0.1 * rng.normal(size=(n, 3))), R2)
    k.F.from_numpy(np.stack([F, F]))
    k.C.fill(0.0)
    assert k.window > 1
    k.V.from_numpy(Rotation.random(n, random_state=6).as_matrix())  # any rotation as the warm start
    k.substep(0, 1)
    U, V, s = k.U.to_numpy(), k.V.to_numpy(), k.sig.to_numpy()
    np.testing.assert_allclose(U @ (s[:, :, None] * np.swapaxes(V, 1, 2)), F, atol=1e-12)
    for Q in (U, V):
        np.testing.assert_allclose(np.swapaxes(Q, 1, 2) @ Q, np.broadcast_to(np.eye(3), Q.shape), atol=1e-10)
    np.testing.assert_allclose(np.sort(s, axis=1)[:, ::-1], np.linalg.svd(F, compute_uv=False), atol=1e-12)
    results = []
    for stale in (np.broadcast_to(np.eye(3), (n, 3, 3)), V):
        k.F.from_numpy(np.stack([F, F]))
        k.V.from_numpy(np.ascontiguousarray(stale))
        k.substep(0, 0)
        results.append([k.U.to_numpy(), k.V.to_numpy(), k.sig.to_numpy(), k.F.to_numpy()[1]])
    for a, b in zip(*results, strict=True):
        np.testing.assert_array_equal(a, b)


def test_svd_adjoint_recovers_the_identity_map(sim):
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


def test_substep_adjoint_matches_finite_differences(sim):
    """L = Σ seeds · (x, v, C, F, Jp) after one substep, the blade 1 cm deep and moving; soil in
    plastic flow (a strained, sheared state) so that the return map, the stress and the contact act."""
    k, n = sim.k, sim.n_particles
    sim.reset(tool_pose=Pose((0.025, 0.02, 0.02), (0.0, 0.0, 0.0)))
    u = np.array([[0.0008, 0.0, 0.0, 0.0, 0.01, 0.0]])
    sim.run(u)  # leaves this step's tool poses in the kernels' fields
    rng = np.random.default_rng(5)
    state = {name: getattr(k, name).to_numpy()[0].astype(float) for name in FIELDS}
    state["F"] = state["F"] + 0.02 * rng.normal(size=(n, 3, 3))
    state["C"] = state["C"] + 2.0 * rng.normal(size=(n, 3, 3))
    state["v"] = state["v"] + 0.05 * rng.normal(size=(n, 3))
    seeds = {name: rng.normal(size=value.shape) for name, value in state.items()}

    def load(values):
        for name in FIELDS:
            getattr(k, name).from_numpy(np.stack([values[name], values[name]]))

    def loss(values) -> float:
        load(values)
        k.substep(0, 0)
        return sum(float((seeds[nm] * getattr(k, nm).to_numpy()[1]).sum()) for nm in FIELDS)

    load(state)
    slots = k.new_slots(1)
    k.substep(0, 0, slots, 0)
    for name in FIELDS:
        grad = np.zeros((2, *state[name].shape))
        grad[1] = seeds[name]
        getattr(k, name).grad.from_numpy(grad)
    for fld in (k.params, k.tool_p, k.tool_R):
        fld.grad.fill(0.0)
    k.substep_grad(0, 0, slots, 0)
    grads = {name: getattr(k, name).grad.to_numpy()[0] for name in FIELDS}
    x, near = state["x"], k.tool_near.to_numpy()
    particles = [int(np.flatnonzero(near)[0]), int(np.argmin(x[:, 2])), int(np.argmax(x[:, 2]))]
    assert near[particles[0]], "one checked particle must be in contact with the tool"
    h = 1e-7
    for p in particles:
        for name, index in (("F", (0, 1)), ("F", (2, 2)), ("C", (1, 0)), ("x", (2,)), ("v", (0,))):
            plus = {nm: value.copy() for nm, value in state.items()}
            minus = {nm: value.copy() for nm, value in state.items()}
            plus[name][(p, *index)] += h
            minus[name][(p, *index)] -= h
            fd = (loss(plus) - loss(minus)) / (2 * h)
            ad = grads[name][(p, *index)]
            what = f"dL/d{name}[{p}, {index}]: FD {fd:.8g}, adjoint {ad:.8g}"
            assert abs(fd - ad) <= 1e-4 * abs(fd) + 1e-6, what
