"""The tool centre point by the pivot method: the tip held on one fixed point from several
orientations of the flange.

For flange poses (R_i, p_i) in the base with the tip on the point q: R_i t + p_i = q for every i,
linear in the TCP offset t (flange frame) and q (base): [R_i  −I] [t; q] = −p_i, solved in least
squares over all poses. The residual of pose i is |R_i t + p_i − q| — how far its tip is from the
common point. The orientation of the tool is not observable this way: it stays the CAD one, and
the measured offset is checked against the CAD offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.errors import CalibrationError
from celebi.geometry import Pose


@dataclass(frozen=True)
class PivotSettings:
    min_poses: int = 4
    min_rotation_deg: float = 20.0  # the largest rotation between two poses (t is unobservable without)
    max_residual_m: float = 0.001  # every pose's tip within this of the common point
    max_cad_difference_m: float = 0.005  # measured vs CAD offset


@dataclass(frozen=True)
class PivotResult:
    flange_T_tool: Pose  # the measured offset, the CAD orientation
    pivot_point_m: np.ndarray  # base frame
    residuals_m: np.ndarray  # per pose
    cad_difference_m: float

    @property
    def rms_m(self) -> float:
        return float(np.sqrt(np.mean(self.residuals_m**2)))


def solve_pivot(base_T_flange: list[np.ndarray], cad_flange_T_tool: Pose,
                settings: PivotSettings = PivotSettings()) -> PivotResult:
    """The TCP offset from flange poses (4×4, base frame) that hold the tip on one point; a
    `CalibrationError` naming the check that failed."""
    s = settings
    if len(base_T_flange) < s.min_poses:
        raise CalibrationError("min_poses", f"{len(base_T_flange)} poses, at least {s.min_poses} needed")
    T = np.stack([np.asarray(t, dtype=float) for t in base_T_flange])
    R = Rotation.from_matrix(T[:, :3, :3])
    span = float(max(np.degrees((R[i].inv() * R).magnitude()).max() for i in range(len(T))))
    if span < s.min_rotation_deg:
        raise CalibrationError("pose_diversity", f"the flange turns at most {span:.1f}° between poses, at "
                                                 f"least {s.min_rotation_deg:g}° needed")
    A = np.concatenate([np.concatenate([T[i, :3, :3], -np.eye(3)], axis=1) for i in range(len(T))])
    b = -T[:, :3, 3].reshape(-1)
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    t, q = x[:3], x[3:]
    residuals = np.linalg.norm(np.einsum("nij,j->ni", T[:, :3, :3], t) + T[:, :3, 3] - q, axis=1)
    cad = float(np.linalg.norm(t - np.asarray(cad_flange_T_tool.position)))
    result = PivotResult(Pose(tuple(t), cad_flange_T_tool.rotvec), q, residuals, cad)
    worst = float(residuals.max())
    if worst > s.max_residual_m:
        raise CalibrationError("pivot_residual_m", f"a pose's tip is {worst * 1e3:.2f} mm from the common "
                                                   f"point, at most {s.max_residual_m * 1e3:g} mm")
    if cad > s.max_cad_difference_m:
        raise CalibrationError("cad_difference_m", f"the measured TCP is {cad * 1e3:.1f} mm from the CAD "
                                                   f"flange_T_tool, at most {s.max_cad_difference_m * 1e3:g} "
                                                   f"mm: check the shovel's mount")
    return result
