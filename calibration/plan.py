"""Pose plans: where the tool goes for a calibration (container frame, as every path the robot runs).

Hand-eye needs views that rotate the board about different axes (a rotation about one axis only
leaves the mount's position along it unobservable) while the board stays in the camera's view:
the tool tip over the container's middle, tilted up to ``tilt_deg`` about its x and y axes and
turned up to ``yaw_deg`` about z, in a fixed, deterministic order. The pivot plan turns the flange
about the tip held at one point above the container.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from celebi.cell import Cell
from celebi.errors import ConfigError
from celebi.geometry import Pose

# (x, y, z fractions of the span; tilt x, tilt y, yaw as fractions of the limits): 12 views, every
# axis tilted both ways, positions spread over the span
_HAND_EYE_PATTERN = (
    (0.5, 0.5, 0.5, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 1.0, 0.0, 0.5),
    (1.0, 1.0, 0.0, -1.0, 0.0, -0.5),
    (0.0, 1.0, 1.0, 0.0, 1.0, 1.0),
    (1.0, 0.0, 1.0, 0.0, -1.0, -1.0),
    (0.5, 0.0, 0.5, 0.7, 0.7, 0.0),
    (0.5, 1.0, 0.5, -0.7, -0.7, 0.0),
    (0.0, 0.5, 0.0, 0.7, -0.7, -1.0),
    (1.0, 0.5, 1.0, -0.7, 0.7, 1.0),
    (0.25, 0.25, 1.0, 0.5, -0.3, 0.8),
    (0.75, 0.75, 0.0, -0.3, 0.5, -0.8),
    (0.5, 0.5, 1.0, 0.0, 0.0, 1.0),
)


def hand_eye_poses(cell: Cell, n: int = 12, tilt_deg: float = 20.0, yaw_deg: float = 25.0,
                   height_m: tuple[float, float] = (0.14, 0.17), span_m: tuple[float, float] = (0.08, 0.04),
                   ) -> list[Pose]:
    """``n`` (3 to 12) tool poses ``container_T_tool`` for hand-eye views: tip heights in ``height_m``
    over the floor (the shovel clear of the wall tops, the wrists clear of the camera mount above),
    within ``span_m`` (x, y) of the container's centre."""
    if not 3 <= n <= len(_HAND_EYE_PATTERN):
        raise ConfigError(f"hand-eye views must be in [3, {len(_HAND_EYE_PATTERN)}], got {n}")
    if not (0 < tilt_deg <= 40 and 0 <= yaw_deg <= 90):
        raise ConfigError(f"tilt_deg must be in (0, 40] and yaw_deg in [0, 90], got {tilt_deg}, {yaw_deg}")
    size = np.asarray(cell.container.size)
    centre = size[:2] / 2
    poses = []
    for fx, fy, fz, ax, ay, az in _HAND_EYE_PATTERN[:n]:
        p = (centre[0] + (fx - 0.5) * span_m[0], centre[1] + (fy - 0.5) * span_m[1],
             height_m[0] + fz * (height_m[1] - height_m[0]))
        R = Rotation.from_euler("zxy", [az * yaw_deg, ax * tilt_deg, ay * tilt_deg], degrees=True)
        poses.append(Pose(p, tuple(R.as_rotvec())))
    return poses


def pivot_poses(point_m, n: int = 6, tilt_deg: float = 25.0) -> list[Pose]:
    """``n`` tool poses ``container_T_tool`` with the tip at ``point_m`` (container frame), the tool
    tilted by ``tilt_deg`` in ``n − 1`` directions around the vertical (the first: upright)."""
    if not (4 <= n <= 24 and 5.0 <= tilt_deg <= 40.0):
        raise ConfigError(f"pivot poses need n in [4, 24] and tilt_deg in [5, 40], got {n}, {tilt_deg}")
    poses = [Pose(tuple(point_m))]
    for k in range(n - 1):
        a = 2 * np.pi * k / (n - 1)
        axis = np.array([np.cos(a), np.sin(a), 0.0])
        poses.append(Pose(tuple(point_m), tuple(axis * np.radians(tilt_deg))))
    return poses
