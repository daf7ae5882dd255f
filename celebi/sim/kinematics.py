"""Tool kinematics: the pose at every substep from the initial pose and the controls, and its adjoint.

Control convention (one row per control step): ``(dx, dy, dz, rx, ry, rz)`` — a translation in
metres in the container frame, then a rotation vector in radians about the tool's **own** axes.
Each substep applies 1/N of both: ``p ← p + t/N`` and ``R ← R · Exp(r/N)``; N substeps of the
same rotation compose exactly to ``R · Exp(r)``. The simulator's contact kernels receive these
poses and return gradients with respect to them; `pose_vjp` carries those back to the controls
and to the initial pose. Kept in float64 numpy whatever the simulator precision: it is tiny.

The inverse, `controls_from_poses`: the control rows that move the tool through given poses — how a
joint trajectory the robot really executes (its FK, resampled at the control step by
`resample_indices`) becomes simulator controls, for the simulated world and for a rollout with the
planned timing (`celebi.tasks.rollout`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def hat(w: np.ndarray) -> np.ndarray:
    """The skew matrix [w]× with [w]× v = w × v."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def exp_so3(phi: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(phi).as_matrix()


def exp_so3_derivatives(phi: np.ndarray) -> np.ndarray:
    """∂Exp(φ)/∂φ_i for i = 0, 1, 2, shape (3, 3, 3) (Gallego & Yezzi 2015, eq. 9)."""
    phi = np.asarray(phi, dtype=float)
    theta2 = float(phi @ phi)
    eye = np.eye(3)
    if theta2 < 1e-12:
        # Series to second order: Exp(φ) ≈ I + [φ] + ½[φ]², so ∂/∂φ_i ≈ [e_i] + ½([e_i][φ] + [φ][e_i]).
        P = hat(phi)
        return np.stack([hat(eye[i]) + 0.5 * (hat(eye[i]) @ P + P @ hat(eye[i])) for i in range(3)])
    R = exp_so3(phi)
    P = hat(phi)
    return np.stack([(phi[i] * P + hat(np.cross(phi, (eye - R)[:, i]))) @ R / theta2 for i in range(3)])


def _check_controls(controls: np.ndarray) -> np.ndarray:
    controls = np.asarray(controls, dtype=float)
    if controls.ndim != 2 or controls.shape[1] != 6:
        raise ValueError(f"controls must have shape (T, 6), got {controls.shape}")
    if not np.all(np.isfinite(controls)):
        bad = np.argwhere(~np.isfinite(controls))[0]
        raise ValueError(
            f"controls must be finite; step {bad[0]}, component {bad[1]} is {controls[tuple(bad)]}"
        )
    return controls


def substep_poses(
    position: np.ndarray, rotvec: np.ndarray, controls: np.ndarray, substeps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Tool positions (T·N+1, 3) and rotations (T·N+1, 3, 3) at every substep boundary."""
    controls = _check_controls(controls)
    T, N = controls.shape[0], int(substeps)
    P = np.empty((T * N + 1, 3))
    R = np.empty((T * N + 1, 3, 3))
    P[0] = position
    R[0] = exp_so3(np.asarray(rotvec, dtype=float))
    for k in range(T):
        dp = controls[k, :3] / N
        E = exp_so3(controls[k, 3:] / N)
        for s in range(N):
            g = k * N + s
            P[g + 1] = P[g] + dp
            R[g + 1] = R[g] @ E
    return P, R


def pose_vjp(
    rotvec: np.ndarray,
    controls: np.ndarray,
    substeps: int,
    R: np.ndarray,
    grad_P: np.ndarray,
    grad_R: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Pull gradients on substep poses back to (controls (T,6), initial pose (6,): position, rotvec).

    ``R`` are the forward rotations from `substep_poses`; ``grad_P``/``grad_R`` are dL/dP and
    dL/dR with the same shapes.
    """
    controls = _check_controls(controls)
    T, N = controls.shape[0], int(substeps)
    g_controls = np.zeros((T, 6))
    aP = np.zeros(3)
    aR = np.zeros((3, 3))
    for k in range(T - 1, -1, -1):
        phi = controls[k, 3:] / N
        E = exp_so3(phi)
        dE = exp_so3_derivatives(phi)
        a_phi = np.zeros(3)
        for s in range(N - 1, -1, -1):
            g = k * N + s
            aP = aP + grad_P[g + 1]
            aR = aR + grad_R[g + 1]
            # P[g+1] = P[g] + t/N ; R[g+1] = R[g] E
            g_controls[k, :3] += aP / N
            aE = R[g].T @ aR
            a_phi += np.einsum("ijk,jk->i", dE, aE)
            aR = aR @ E.T
        g_controls[k, 3:] = a_phi / N
    aP = aP + grad_P[0]
    aR = aR + grad_R[0]
    g_rotvec = np.einsum("ijk,jk->i", exp_so3_derivatives(np.asarray(rotvec, dtype=float)), aR)
    return g_controls, np.concatenate([aP, g_rotvec])

def resample_indices(n_samples: int, dt_s: float, step_s: float) -> np.ndarray:
    """Indices of the samples at every ``step_s`` (a multiple of ``dt_s``), the last one included."""
    stride = int(round(step_s / dt_s))
    if stride < 1 or abs(stride * dt_s - step_s) > 1e-9:
        raise ValueError(f"the simulator step {step_s} s must be a multiple of the trajectory's {dt_s} s")
    idx = np.arange(0, n_samples, stride)
    return idx if idx[-1] == n_samples - 1 else np.append(idx, n_samples - 1)


def controls_from_poses(poses: np.ndarray) -> np.ndarray:
    """Control rows (K−1, 6) that move the tool through the K poses (K, 4, 4) of the container frame."""
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) < 2:
        raise ValueError(f"poses must have shape (K >= 2, 4, 4), got {poses.shape}")
    dp = poses[1:, :3, 3] - poses[:-1, :3, 3]
    rel = np.einsum("kji,kjl->kil", poses[:-1, :3, :3], poses[1:, :3, :3])  # R_kᵀ R_{k+1}
    return np.hstack([dp, Rotation.from_matrix(rel).as_rotvec()])
