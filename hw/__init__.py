"""Celebi's hardware layer: UR5e kinematics and IK, Ruckig smoothing, safety, robot and camera drivers.

Skill waypoints (container frame) → :func:`plan_skill` (Ruckig-timed straight segments, 500 Hz
samples, Pinocchio IK, joint-limit checks) → :class:`SafetyGuard` (workspace, joint margins, TCP
speed, the whole shovel solid against the container walls and floor, duration) → a :class:`Robot`.
The names below load their module on first use, so a camera-only process (``hw.cameras``,
``hw.protocols``) never imports Pinocchio or Ruckig; the real drivers import their vendor SDKs
(ur-rtde, pyrealsense2, zivid) only when they connect. See docs/hardware.md.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Camera": "hw.protocols", "CameraPose": "hw.protocols", "PointCloud": "hw.protocols",
    "Robot": "hw.protocols", "RobotStatus": "hw.protocols",
    "HardwareConfig": "hw.config", "load_hardware_config": "hw.config",
    "make_camera": "hw.devices", "make_robot": "hw.devices", "register_camera": "hw.devices",
    "register_robot": "hw.devices",
    "CellKinematics": "hw.kinematics", "forward_kinematics": "hw.kinematics", "frame_id": "hw.kinematics",
    "frame_jacobian": "hw.kinematics", "load_model": "hw.kinematics", "se3": "hw.kinematics",
    "solve_ik": "hw.kinematics",
    "PlanReport": "hw.planner", "RobotPlan": "hw.planner", "plan_skill": "hw.planner",
    "SafetyGuard": "hw.safety",
    "JointTrajectory": "hw.trajectory", "plan_joint_move": "hw.trajectory",
    "Violation": "hw.violations",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'hw' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
