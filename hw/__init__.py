"""Celebi's hardware layer: UR5e kinematics and IK, Ruckig smoothing, safety, robot and camera drivers.

Skill waypoints (container frame) → :func:`plan_skill` (Ruckig-timed straight segments, 500 Hz
samples, Pinocchio IK, joint-limit checks) → :class:`SafetyGuard` (workspace, joint margins, TCP
speed, container clearance, duration) → a :class:`Robot`. Importing ``hw`` needs only the core
dependencies; the real drivers import their vendor SDKs (ur-rtde, pyrealsense2, zivid) when they
connect. See docs/hardware.md.
"""

from hw.config import CellConfig, Transform, load_cell_config
from hw.devices import make_camera, make_robot, register_camera, register_robot
from hw.kinematics import forward_kinematics, frame_id, frame_jacobian, load_model, solve_ik
from hw.planner import PlanReport, SkillPlan, plan_skill
from hw.protocols import Camera, CameraPose, PointCloud, Robot, RobotStatus
from hw.safety import SafetyGuard
from hw.trajectory import JointTrajectory, plan_joint_move

__all__ = [
    "Camera", "CameraPose", "CellConfig", "JointTrajectory", "PlanReport", "PointCloud", "Robot",
    "RobotStatus", "SafetyGuard", "SkillPlan", "Transform", "forward_kinematics", "frame_id",
    "frame_jacobian", "load_cell_config", "load_model", "make_camera", "make_robot", "plan_joint_move",
    "plan_skill", "register_camera", "register_robot", "solve_ik",
]
