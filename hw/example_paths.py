"""Excavation- and levelling-like waypoint paths for tests, benchmarks and a first dry run.

They follow the stage structure of the paper's skills (DESIGN §2) at the default container
(0.24 × 0.12 × 0.12 m) and velocities (0.05 m/s, 0.5 rad/s), so the hardware layer can be
exercised without the skills module. They are not the skills: ``celebi.skills`` maps Θ to
waypoints; these are fixed, plausible instances with about 300 simulator steps each.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from celebi.skills.waypoints import ToolPose, Waypoint, WaypointPath


def _pose(p: np.ndarray, R: Rotation) -> ToolPose:
    return ToolPose(tuple(float(v) for v in p), tuple(float(v) for v in R.as_rotvec()))


def excavation_path(
    start_m: tuple[float, float, float] = (0.05, 0.06, 0.14),
    d_move_m: float = 0.03,
    phi_rot_rad: float = 0.3,
    d_ins_m: float = 0.05,
    phi_push_rad: float = 0.25,
    d_push_m: float = 0.05,
    d_lift_m: float = 0.06,
    speed_mps: float = 0.05,
    rot_speed_radps: float = 0.5,
) -> WaypointPath:
    """Move along x while turning about the tool x axis, insert along the blade, push at an angle
    below horizontal, then return to the neutral angle while lifting."""
    p = np.array(start_m, dtype=float)
    R = Rotation.identity()
    wps = [Waypoint(_pose(p, R), "start")]
    p = p + [d_move_m, 0.0, 0.0]
    R = Rotation.from_rotvec([phi_rot_rad, 0.0, 0.0])
    wps.append(Waypoint(_pose(p, R), "move"))
    p = p - d_ins_m * R.as_matrix()[:, 2]  # along the blade, tip first
    wps.append(Waypoint(_pose(p, R), "insert"))
    p = p + d_push_m * np.array([np.cos(phi_push_rad), 0.0, -np.sin(phi_push_rad)])
    wps.append(Waypoint(_pose(p, R), "push"))
    p = p + [0.0, 0.0, d_lift_m]
    wps.append(Waypoint(_pose(p, Rotation.identity()), "lift"))
    return WaypointPath("excavate", tuple(wps), speed_mps, rot_speed_radps)


def levelling_path(
    start_m: tuple[float, float, float] = (0.03, 0.06, 0.13),
    phi_rot_rad: float = -0.4,
    d_move_m: float = 0.02,
    d_des_m: float = 0.05,
    d_level_m: float = 0.12,
    speed_mps: float = 0.05,
    rot_speed_radps: float = 0.5,
) -> WaypointPath:
    """Tilt the blade about the tool y axis, move along x, descend, level along x in two collinear
    stages (the tool must not stop between them), then lift and reset the angle."""
    p = np.array(start_m, dtype=float)
    R0 = Rotation.identity()
    R = Rotation.from_rotvec([0.0, phi_rot_rad, 0.0])
    wps = [Waypoint(_pose(p, R0), "start"), Waypoint(_pose(p, R), "rotate")]
    p = p + [d_move_m, 0.0, 0.0]
    wps.append(Waypoint(_pose(p, R), "move"))
    p = p - [0.0, 0.0, d_des_m]
    wps.append(Waypoint(_pose(p, R), "descend"))
    for name in ("level_1", "level_2"):
        p = p + [d_level_m / 2, 0.0, 0.0]
        wps.append(Waypoint(_pose(p, R), name))
    p = p + [0.0, 0.0, d_des_m]
    wps.append(Waypoint(_pose(p, R0), "lift"))
    return WaypointPath("level", tuple(wps), speed_mps, rot_speed_radps)
