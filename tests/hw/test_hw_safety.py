"""Safety checks: every unsafe request is rejected with its reason, and never reaches the driver."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from celebi.errors import ConfigError
from celebi.geometry import Box, Pose
from hw.config import HardwareConfig, SafetyConfig
from hw.errors import ProtectiveStopError, SafetyViolation
from hw.example_paths import excavation_path
from hw.kinematics import frame_id, se3, solve_ik
from hw.planner import plan_skill
from hw.protocols import ExecutionResult, ExecutionStatus, Robot, RobotStatus
from hw.safety import SafetyGuard, below_top_vertices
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

    def joint_velocities(self) -> np.ndarray:
        return np.zeros(6)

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
    return plan_skill(excavation_path(), HardwareConfig(), model=model)


def _guard(model, **safety) -> SafetyGuard:
    hw_config = HardwareConfig()
    return SafetyGuard(hw_config.replace(safety=hw_config.safety.replace(**safety)), model)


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


def test_every_failed_check_is_reported_as_a_record(model, safe_plan):
    guard = _guard(model, max_duration_s=1.0, max_tcp_speed_mps=0.01)
    problems = guard.violations(safe_plan.trajectory)
    by_check = {v.check: v for v in problems}
    assert {"duration", "tcp_speed"} <= set(by_check)
    assert by_check["tcp_speed"].limit == 0.01 and by_check["tcp_speed"].value > 0.01
    assert by_check["duration"].value == pytest.approx(safe_plan.trajectory.duration_s)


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
    with pytest.raises(ConfigError, match="max_tcp_speed_mps: Input should be greater than 0"):
        SafetyConfig(max_tcp_speed_mps=0.0)
    with pytest.raises(ConfigError, match="workspace_min_m must be below workspace_max_m"):
        SafetyConfig(workspace_min_m=(1.0, 0.0, 0.0), workspace_max_m=(0.5, 1.0, 1.0))


# --- the whole shovel solid against the walls ---------------------------------------------------
# Tool frame (celebi.cell): x = normal of the blade's front face, y along its width, z tip → handle;
# the blade lies behind the front face (x ∈ [-t, 0]), the plates stand on it (x ∈ [0, h]).


def _hold(model, hw_config, container_T_tool: Pose) -> JointTrajectory:
    """The arm holding the tool at one container-frame pose (a trajectory of 3 equal samples)."""
    oM = se3(hw_config.cell.container.base_T_container @ container_T_tool)
    seed = np.array(hw_config.home_q_rad)
    q = solve_ik(model, model.createData(), seed, oM, frame_id(model), hw_config.ik).q
    return JointTrajectory(np.tile(q, (3, 1)), hw_config.dt_s)


def _tool_at(R: Rotation, point_tool: np.ndarray, point_container: np.ndarray) -> Pose:
    """The tool pose with rotation R that puts the tool-frame point at the container-frame point."""
    return Pose(tuple(point_container - R.apply(point_tool)), tuple(R.as_rotvec()))


def _old_blade_points(hw_config) -> np.ndarray:
    """What the guard used to check: the blade's front face only (corners and edge midpoints)."""
    s = hw_config.cell.shovel
    h = s.blade_width / 2
    return np.array([[0, y, z] for y in (-h, 0.0, h) for z in (0.0, s.blade_length / 2, s.blade_length)])


def _parts(violations) -> set[str]:
    return {v.part for v in violations if v.check == "wall_clearance"}


def test_only_a_side_plate_into_the_back_wall_is_refused(model, hw_config):
    s, c = hw_config.cell.shovel, hw_config.safety.wall_clearance_m
    # Front face toward the back wall (tool x ≈ -container x), blade vertical, turned 60° about the
    # vertical so that the +y side plate's outer edge (h, W/2, ·) leads, t·sin 60° ahead of the back
    # plate and h·cos 60° ahead of the blade's front face.
    R = Rotation.from_euler("z", 180 - 60, degrees=True)
    corner = np.array([s.wall_height, s.blade_width / 2, 0.0])
    pose = _tool_at(R, corner, np.array([c - 0.001, 0.06, 0.03]))  # that corner 1 mm inside the clearance
    X = pose.apply(_old_blade_points(hw_config))
    assert X[:, 0].min() > c, "the blade's front face alone keeps its clearance: the old check passed this"
    problems = SafetyGuard(hw_config, model).violations(_hold(model, hw_config, pose))
    assert _parts(problems) == {"side_plate_pos_y"}, problems
    (v,) = problems
    assert v.wall == "back" and v.value == pytest.approx(c - 0.001, abs=1e-6) and v.limit == c


def test_the_back_plate_into_a_side_wall_is_refused(model, hw_config):
    """The back plate stands between the side plates and meets them along its ends, so no pose puts
    it further into a wall than the side plates' inner edges; here it leads together with them,
    the blade is clear, and the old face-only check passed."""
    s, c = hw_config.cell.shovel, hw_config.safety.wall_clearance_m
    # Front face toward the side wall y = 0, handle end tilted toward it: the edge (h, ·, L) of the
    # back plate at the handle end leads.
    R = Rotation.from_euler("z", -90, degrees=True) * Rotation.from_euler("y", 20, degrees=True)
    corner = np.array([s.wall_height, 0.0, s.blade_length])
    pose = _tool_at(R, corner, np.array([0.12, c - 0.002, 0.09]))
    assert pose.apply(_old_blade_points(hw_config))[:, 1].min() > c, "the old check passed this"
    problems = SafetyGuard(hw_config, model).violations(_hold(model, hw_config, pose))
    v = {p.part: p for p in problems}["back_plate"]
    assert v.wall == "side_y0" and v.value == pytest.approx(c - 0.002, abs=1e-6)
    assert "blade" not in _parts(problems)
    side = [p for p in problems if p.part.startswith("side_plate")]
    assert all(p.value >= v.value - 1e-9 for p in side), "no side plate reaches further than the back plate"


def test_the_blade_thickness_behind_its_face_counts(model, hw_config):
    s, c = hw_config.cell.shovel, hw_config.safety.wall_clearance_m
    # Neutral orientation (front face toward +x), the blade's back face 1 mm inside the back wall's clearance.
    back_face = np.array([-s.thickness, 0.0, 0.0])
    pose = _tool_at(Rotation.identity(), back_face, np.array([c - 0.001, 0.06, 0.03]))
    assert pose.apply(_old_blade_points(hw_config))[:, 0].min() > c, "the front face alone is clear"
    problems = SafetyGuard(hw_config, model).violations(_hold(model, hw_config, pose))
    assert _parts(problems) == {"blade"} and problems[0].wall == "back"


def test_a_part_above_the_wall_tops_may_pass_over_the_wall(model, hw_config):
    """Only what is below the wall tops must keep clear: a tilted shovel may reach over a wall."""
    H = hw_config.cell.container.size[2]
    # Blade tilted 40° with its handle end leaning out over the back wall, below the tops only near the tip.
    R = Rotation.from_euler("y", -40, degrees=True)
    pose = _tool_at(R, np.zeros(3), np.array([0.05, 0.06, H - 0.02]))
    assert pose.apply(_old_blade_points(hw_config))[:, 0].min() < 0, "the handle end is beyond the back wall"
    guard = SafetyGuard(hw_config, model)
    assert [v for v in guard.violations(_hold(model, hw_config, pose)) if v.check == "wall_clearance"] == []
    d = guard.wall_distances(_hold(model, hw_config, pose))[0]
    assert np.all(d[:, 0] > hw_config.safety.wall_clearance_m), "below the tops it keeps its clearance"


def test_below_top_vertices_give_the_exact_distance_of_a_tilted_box():
    """A unit cube tilted 45° about y, cut by z = top: its part below the top reaches exactly as far."""
    box = Box("b", (0.0, 0.0, 0.0), (0.5, 0.5, 0.5))
    R = Rotation.from_euler("y", 45, degrees=True)
    corners = R.apply(box.corners())
    for top in (-0.3, 0.0, 0.2):
        points, mask = below_top_vertices(corners[None], top)
        # in the x–z plane the cube is a diamond of half-diagonal √2/2, widest at z = 0: below
        # z = top < 0 it reaches |x| = √2/2 + top, below a top above 0 the full √2/2
        expected = np.sqrt(2) / 2 + min(top, 0.0)
        assert points[0][mask[0]][:, 0].max() == pytest.approx(expected, abs=1e-12), top


# --- the arm's links against the cell's obstacles (hw.arm_collision) ------------------------------


def _joint_origin(model, data, q, joint: str) -> tuple[np.ndarray, np.ndarray]:
    """A joint frame's origin and rotation in the base frame at ``q`` (Pinocchio's FK)."""
    import pinocchio as pin

    pin.forwardKinematics(model, data, q)
    M = data.oMi[model.getJointId(joint)]
    return M.translation.copy(), M.rotation.copy()


def test_a_links_distance_to_the_table_matches_an_independent_formula(model):
    """The upper arm's capsule over the table: its distance is the lower end of its segment above the
    table top minus its radius, computed here from the joint frame without coal."""
    from hw.arm_collision import UR5E_LINKS, ArmCollisionChecker

    hw_config = HardwareConfig()
    checker = ArmCollisionChecker(model, hw_config.cell)
    table = [i for i, (_, o) in enumerate(checker.pairs) if o == "table"]
    upper = next(i for i in table if checker.pairs[i][0] == "upper_arm")
    link = next(lk for lk in UR5E_LINKS if lk.name == "upper_arm")
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = np.array(hw_config.home_q_rad) + rng.uniform(-0.3, 0.3, 6)
        p, R = _joint_origin(model, model.createData(), q, link.joint)
        ends = p + (R @ np.array([link.start, link.end]).T).T
        expected = ends[:, 2].min() - link.radius_m - hw_config.cell.container.base_T_container.position[2]
        assert checker.distances(q[None])[0, upper] == pytest.approx(expected, abs=1e-6)


def test_a_camera_mount_only_the_elbow_would_hit_refuses_a_plan_the_shovel_checks_pass(model, safe_plan):
    """The packaged path is safe for the shovel; a cell whose camera mount hangs where the elbow
    passes (and nowhere near the tool) makes the guard refuse it, naming the elbow's links and the
    mount — the shovel checks alone would have let the arm run into it."""
    from hw.arm_collision import ArmCollisionChecker

    traj = safe_plan.trajectory
    assert _guard(model).violations(traj) == []
    k = len(traj) // 2
    elbow, _ = _joint_origin(model, model.createData(), traj.q[k], "elbow_joint")
    hw_config = HardwareConfig()
    cell = hw_config.cell.replace(camera=hw_config.cell.camera.replace(
        base_T_camera=Pose(tuple(elbow), (np.pi, 0.0, 0.0))))
    guard = SafetyGuard(hw_config.replace(cell=cell), model)
    found = [v for v in guard.violations(traj) if v.check == "arm_clearance"]
    assert found and {v.wall for v in found} == {"camera mount"}
    assert {v.part for v in found} & {"upper_arm", "elbow", "forearm"}
    assert all(v.value < 0.01 for v in found)
    assert not [v for v in guard.violations(traj) if v.check in ("wall_clearance", "floor_clearance")]
    assert ArmCollisionChecker(model, cell).distances(traj.q[k:k + 1]).min() < 0  # inside the mount there
    robot = SpyRobot(traj.q[0])
    with pytest.raises(SafetyViolation, match="camera mount"):
        guard.execute(robot, traj)
    assert robot.calls == []  # refused before any driver call


def test_a_camera_mount_beside_the_shoulder_refuses_a_plan_the_moving_links_never_come_near(model, safe_plan):
    """The base and the shoulder have shapes too: a mount hung low beside the shoulder's vertical
    housing is hit by it (its distance as an independent formula gives it); the base and the shoulder
    are never reported against the table they stand on."""
    from hw.arm_collision import UR5E_LINKS, ArmCollisionChecker

    traj = safe_plan.trajectory
    hw_config = HardwareConfig()
    checker = ArmCollisionChecker(model, hw_config.cell)
    assert ("base", "table") not in checker.pairs and ("shoulder", "table") not in checker.pairs
    shoulder = next(lk for lk in UR5E_LINKS if lk.name == "shoulder")
    # the shoulder's axis is the base's z: a box centred 0.11 m from it at mid-height, 0.12 m wide
    mount_at = np.array([-0.11, 0.0, 0.08])
    cell = hw_config.cell.replace(camera=hw_config.cell.camera.replace(
        base_T_camera=Pose(tuple(mount_at), (np.pi, 0.0, 0.0))))
    d = ArmCollisionChecker(model, cell).distances(traj.q[:1])[0]
    pairs = ArmCollisionChecker(model, cell).pairs
    expected = 0.11 - 0.06 - shoulder.radius_m  # box face to the vertical segment, minus the radius
    assert d[pairs.index(("shoulder", "camera mount"))] == pytest.approx(expected, abs=1e-6)
    guard = SafetyGuard(hw_config.replace(cell=cell), model)
    found = [v for v in guard.violations(traj) if v.check == "arm_clearance"]
    assert found and {v.part for v in found} >= {"shoulder"} and {v.wall for v in found} == {"camera mount"}
    robot = SpyRobot(traj.q[0])
    with pytest.raises(SafetyViolation, match="shoulder"):
        guard.execute(robot, traj)
    assert robot.calls == []
