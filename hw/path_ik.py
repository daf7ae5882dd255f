"""IK along a densely sampled tool path, kept on one branch.

Each sample is solved by :func:`hw.kinematics.solve_ik` warm-started from a linear
extrapolation of the previous two solutions (at 500 Hz within about a micrometre, so a single
step converges), and that step reuses the DLS gain of an earlier sample (a chord step) until it
no longer converges in one step; then a fresh Jacobian is computed. Every sample still meets the
full IK tolerances. Continuity is then checked, not assumed: a joint jump larger than
``IKConfig.max_joint_step_rad`` between consecutive samples, or a change of the elbow or wrist
sign, is a branch flip and raises :class:`~hw.errors.BranchFlipError` naming the sample.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from hw.config import IKConfig
from hw.errors import BranchFlipError, IKError
from hw.kinematics import DEFAULT_IK, solve_ik, try_chord_step

SINGULARITY_CHECK_EVERY = 10  # samples; σ_min changes slowly (≤ 0.06 rad of joint motion per 10 samples)


def branch_signature(q: np.ndarray) -> tuple[int, int]:
    """(elbow, wrist) configuration signs of a UR arm: sign of sin(q3) and of sin(q5).

    The elbow flips through q3 = 0 (arm stretched) and the wrist through q5 = 0; both are
    singular, so a continuous path can change neither sign.
    """
    return int(np.sign(np.sin(q[2]))), int(np.sign(np.sin(q[4])))


def solve_path_ik(
    model: pin.Model,
    data: pin.Data,
    oMdes: list[pin.SE3],
    q_seed: np.ndarray,
    fid: int,
    cfg: IKConfig = DEFAULT_IK,
    dt_s: float | None = None,
    achieved: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Joint configurations (N, nq) for the tool poses ``oMdes``, the first seeded at ``q_seed``.

    ``dt_s`` only labels errors with the sample's time. If ``achieved = (P, R)`` arrays of shapes
    (N, 3) and (N, 3, 3) are given, they receive the tool pose FK gives at each solution (the
    solver's own last FK evaluation, which is at the returned configuration).
    """
    n = len(oMdes)
    Q = np.empty((n, model.nq))
    q1 = q2 = np.asarray(q_seed, dtype=float)  # the last two solutions, newest first

    def where(k: int) -> str:
        return f"sample {k}" + (f" (t={k * dt_s:.3f} s)" if dt_s else "")

    gain = None
    for k in range(n):
        # Linear extrapolation: within ~q̈·dt² (about a micrometre at 500 Hz) of the solution, so one
        # Newton step converges. Higher orders amplify the solver's residuals instead.
        guess = 2.0 * q1 - q2 if k > 1 else q1
        check = k % SINGULARITY_CHECK_EVERY == 0 or k == n - 1
        q = None if check or gain is None else try_chord_step(model, data, guess, oMdes[k], fid, cfg, gain)
        if q is None:
            try:
                res = solve_ik(model, data, guess, oMdes[k], fid, cfg, check_singularity=check, gain=gain)
            except IKError as e:
                raise type(e)(f"path IK failed at {where(k)} of {n}: {e}") from e
            q = res.q
            gain = res.gain if res.gain is not None else gain  # reused until a chord step falls short
        Q[k] = q
        if achieved is not None:
            oMt = data.oMf[fid]
            achieved[0][k], achieved[1][k] = oMt.translation, oMt.rotation
        q1, q2 = q, (q1 if k > 0 else q)

    # Continuity, checked on the whole path at once: no large jump, no elbow/wrist sign change.
    if n > 1:
        jump = np.abs(np.diff(Q, axis=0))
        bad = np.flatnonzero(jump.max(axis=1) > cfg.max_joint_step_rad)
        if bad.size:
            k, j = int(bad[0]) + 1, int(np.argmax(jump[bad[0]]))
            raise BranchFlipError(
                f"path IK jumped at {where(k)}: {model.names[j + 1]} moved {jump[k - 1, j]:.4f} rad in one "
                f"sample (max_joint_step_rad {cfg.max_joint_step_rad}); the path leaves the seed's branch "
                "or passes too close to a singularity"
            )
        sig = np.sign(np.sin(Q[:, [2, 4]]))
        bad = np.flatnonzero(np.any(sig != sig[0], axis=1))
        if bad.size:
            k = int(bad[0])
            raise BranchFlipError(
                f"path IK changed branch at {where(k)}: (elbow, wrist) signs "
                f"{branch_signature(Q[0])} -> {branch_signature(Q[k])}"
            )
    return Q
