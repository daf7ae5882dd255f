"""Tool kinematics: substep composition and its adjoint against finite differences (numpy only)."""

from __future__ import annotations

import numpy as np

from celebi.sim.kinematics import exp_so3, exp_so3_derivatives, pose_vjp, substep_poses


def test_substeps_compose_to_the_whole_step():
    u = np.array([[0.01, -0.02, 0.005, 0.1, -0.3, 0.2]])
    P, R = substep_poses([0.1, 0.2, 0.3], [0.2, 0.0, -0.1], u, substeps=20)
    np.testing.assert_allclose(P[-1], [0.11, 0.18, 0.305], atol=1e-15)
    # rotations are about the tool's own axes: R_end = R_0 · Exp(r)
    np.testing.assert_allclose(R[-1], exp_so3(np.array([0.2, 0.0, -0.1])) @ exp_so3(u[0, 3:]), atol=1e-12)


def test_exp_derivative_matches_finite_difference():
    for phi in (np.array([0.3, -0.2, 0.5]), np.array([1e-9, 0.0, 2e-9])):
        D = exp_so3_derivatives(phi)
        for i in range(3):
            e = np.zeros(3)
            e[i] = 1e-6
            fd = (exp_so3(phi + e) - exp_so3(phi - e)) / 2e-6
            np.testing.assert_allclose(D[i], fd, atol=1e-8)


def test_pose_adjoint_matches_finite_difference():
    rng = np.random.default_rng(0)
    u = rng.normal(scale=0.05, size=(3, 6))
    p0, r0 = np.array([0.1, 0.0, 0.2]), np.array([0.1, 0.4, -0.2])
    n = 4
    wP, wR = rng.normal(size=(3 * n + 1, 3)), rng.normal(size=(3 * n + 1, 3, 3))

    def loss(u, p0, r0):
        P, R = substep_poses(p0, r0, u, n)
        return (wP * P).sum() + (wR * R).sum()

    _, R = substep_poses(p0, r0, u, n)
    g_u, g_pose = pose_vjp(r0, u, n, R, wP, wR)
    h = 1e-6
    for k in range(3):
        for j in range(6):
            up, um = u.copy(), u.copy()
            up[k, j] += h
            um[k, j] -= h
            assert abs((loss(up, p0, r0) - loss(um, p0, r0)) / (2 * h) - g_u[k, j]) < 1e-6
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        fd = (loss(u, p0 + e[:3], r0 + e[3:]) - loss(u, p0 - e[:3], r0 - e[3:])) / (2 * h)
        assert abs(fd - g_pose[j]) < 1e-6
