"""Safety checks: every unsafe request is rejected with its reason, and never reaches the driver."""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest

from hw.config import CellConfig, SafetyConfig
from hw.errors import ProtectiveStopError, SafetyViolation
from hw.example_paths import excavation_path
from hw.planner import plan_skill
from hw.protocols import ExecutionResult, ExecutionStatus, Robot, RobotStatus
from hw.safety import SafetyGuard
from hw.trajectory import JointTrajectory


class SpyRobot(Robot):
    """Records every call; a test asserts that an unsafe request produced none."""

    name = "spy"

    def __init__(self, q: np.ndarray, protective_stop: bool = False):
        self.q, self.protective_stop, self.calls = np.asarray(q, dtype=float), protective_stop, []

    @property
    def is_connected(self) -> bool:
        return True

    def connect(self) -> None:
        self.calls.append("connect")

    def close(self) -> None:
        self.calls.append("close")

    def joint_positions(self) -> np.ndarray:
        self.calls.append("joint_positions")
        return self.q

    def execute(self, trajectory, progress=None, abort: threading.Event | None = None) -> ExecutionResult:
        self.calls.append("execute")
        self.q = trajectory.q[-1]
        return ExecutionResult(ExecutionStatus.COMPLETED, len(trajectory) - 1, len(trajectory), 0.0, self.q)

    def stop(self) -> None:
        self.calls.append("stop")

    def status(self) -> RobotStatus:
        self.calls.append("status")
        return RobotStatus(connected=True, q_rad=self.q, protective_stop=self.protective_stop)


@pytest.fixture(scope="module")
def safe_plan(model):
    return plan_skill(excavation_path(), CellConfig(), model=model)


def _guard(model, **safety) -> SafetyGuard:
    cell = CellConfig()
    return SafetyGuard(dataclasses.replace(cell, safety=dataclasses.replace(cell.safety, **safety)), model)


def test_safe_plan_passes_and_is_executed(model, safe_plan):
    traj = safe_plan.trajectory
    robot = SpyRobot(traj.q[0])
    result = _guard(model).execute(robot, traj)
    assert result.status is ExecutionStatus.COMPLETED
    assert robot.calls == ["status", "joint_positions", "execute"]


def _shifted(traj: JointTrajectory, joint: int, offset: float) -> JointTrajectory:
    q = traj.q.copy()
    q[:, joint] += offset
    return JointTrajectory(q, traj.dt_s)


def _time_scaled(traj: JointTrajectory, factor: int) -> JointTrajectory:
    """The same path played ``factor`` times faster."""
    return JointTrajectory(traj.q[::factor], traj.dt_s)


UNSAFE = {
    "workspace box": (dict(workspace_max_m=(0.75, 0.35, 0.09)), None, "leaves the workspace box"),
    "TCP speed": (dict(max_tcp_speed_mps=0.03), None, "TCP speed .* exceeds max_tcp_speed_mps"),
    "duration": (dict(max_duration_s=1.0), None, "duration .* exceeds max_duration_s"),
    "wall clearance": (dict(wall_clearance_m=0.05), None, "closer than wall_clearance_m"),
    "floor": (dict(floor_clearance_m=0.2), None, "below the container floor"),
    "joint margin": (dict(joint_margin_rad=0.05), ("shift", 4, 2 * np.pi - 1.6), "wrist_2_joint position"),
    "joint speed": ({}, ("fast", 25), "speed .* outside the allowed"),
}


@pytest.mark.parametrize("case", list(UNSAFE), ids=list(UNSAFE))
def test_unsafe_request_is_rejected_before_any_driver_call(model, safe_plan, case):
    safety, edit, reason = UNSAFE[case]
    traj = safe_plan.trajectory
    if edit and edit[0] == "shift":
        traj = _shifted(traj, edit[1], edit[2])
    elif edit and edit[0] == "fast":
        traj = _time_scaled(traj, edit[1])
    robot = SpyRobot(traj.q[0])
    with pytest.raises(SafetyViolation, match=reason) as info:
        _guard(model, **safety).execute(robot, traj)
    assert robot.calls == [], f"the driver was called despite a failed check: {robot.calls}"
    assert info.value.violations, "the rejection must list its reasons"


def test_wrong_sample_period_is_rejected_before_any_driver_call(model, safe_plan):
    traj = JointTrajectory(safe_plan.trajectory.q, 0.008)
    robot = SpyRobot(traj.q[0])
    with pytest.raises(SafetyViolation, match="not the control period"):
        _guard(model).execute(robot, traj)
    assert robot.calls == []


def test_every_failed_check_is_reported(model, safe_plan):
    guard = _guard(model, max_duration_s=1.0, max_tcp_speed_mps=0.01)
    problems = guard.violations(safe_plan.trajectory)
    assert any("duration" in p for p in problems) and any("TCP speed" in p for p in problems)


def test_robot_away_from_the_start_is_rejected_without_execute(model, safe_plan):
    traj = safe_plan.trajectory
    robot = SpyRobot(traj.q[0] + 0.1)
    with pytest.raises(SafetyViolation, match="not at the trajectory's start"):
        _guard(model).execute(robot, traj)
    assert "execute" not in robot.calls


def test_protective_stop_is_rejected_without_execute(model, safe_plan):
    traj = safe_plan.trajectory
    robot = SpyRobot(traj.q[0], protective_stop=True)
    with pytest.raises(ProtectiveStopError):
        _guard(model).execute(robot, traj)
    assert "execute" not in robot.calls


def test_safety_config_rejects_bad_values_with_the_field_name():
    with pytest.raises(ValueError, match="max_tcp_speed_mps must be finite and > 0"):
        SafetyConfig(max_tcp_speed_mps=0.0)
    with pytest.raises(ValueError, match="workspace_min_m must be below workspace_max_m"):
        SafetyConfig(workspace_min_m=(1.0, 0.0, 0.0), workspace_max_m=(0.5, 1.0, 1.0))
