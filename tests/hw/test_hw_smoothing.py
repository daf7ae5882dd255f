"""Ruckig Cartesian smoothing and the whole planning pipeline: limits, straightness, timing."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from celebi.errors import ConfigError
from celebi.geometry import Pose
from hw.cartesian import plan_cartesian, plan_waypoint_path
from hw.config import CartesianConfig, HardwareConfig
from hw.errors import IKError, TrajectoryLimitError
from hw.example_paths import excavation_path, levelling_path
from hw.kinematics import forward_kinematics, frame_id, se3, solve_ik
from hw.planner import plan_park, plan_skill
from hw.safety import SafetyGuard
from hw.trajectory import JointTrajectory, check_limits, limit_violations, plan_joint_move

DT = 0.002
LIM = CartesianConfig()


def _straight(n_wp: int, length_m: float = 0.1) -> list[Pose]:
    return [Pose((0.05 + length_m * k / (n_wp - 1), 0.06, 0.1)) for k in range(n_wp)]


@pytest.mark.parametrize("path", [excavation_path(), levelling_path()], ids=lambda p: p.skill)
def test_smoothed_path_respects_every_cartesian_limit(path):
    s = plan_waypoint_path(path, LIM).sample(DT)
    v = np.linalg.norm(s.linear_velocity_mps, axis=1)
    assert v.max() <= path.translational_speed_mps * (1 + 1e-9)
    assert s.angular_speed_radps.max() <= path.rotational_speed_radps * (1 + 1e-9)
    a = np.linalg.norm(np.diff(s.linear_velocity_mps, axis=0), axis=1) / DT
    assert a.max() <= LIM.max_acceleration_mps2 * 1.01
    alpha = np.abs(np.diff(s.angular_speed_radps)) / DT
    assert alpha.max() <= LIM.max_angular_acceleration_radps2 * 1.01
    jerk = np.linalg.norm(np.diff(s.linear_velocity_mps, 2, axis=0), axis=1) / DT**2
    assert jerk.max() <= LIM.max_jerk_mps3 * 1.05


def test_segments_are_straight_and_reach_every_waypoint():
    path = excavation_path()
    traj = plan_waypoint_path(path, LIM)
    s = traj.sample(DT)
    for k, seg in enumerate(traj.segments):
        on = s.segment == k
        rel = s.position_m[on] - seg.p0
        if np.linalg.norm(seg.dp) > 0:
            perp = rel - np.outer(rel @ seg.dp / (seg.dp @ seg.dp), seg.dp)
            assert np.abs(perp).max() < 1e-12
    for t, wp in zip(traj.waypoint_times_s, path.waypoints, strict=True):
        k = int(round(t / DT))
        np.testing.assert_allclose(s.position_m[k], wp.pose.position, atol=1e-9)
        assert np.linalg.norm(Rotation.from_matrix(s.rotation[k].T @ wp.pose.rotation).as_rotvec()) < 1e-9


def test_tool_passes_through_collinear_waypoints_without_stopping():
    one = plan_cartesian(_straight(2), LIM, 0.05, 0.5)
    split = plan_cartesian(_straight(4), LIM, 0.05, 0.5)
    assert split.duration_s == pytest.approx(one.duration_s, abs=1e-9)
    s = split.sample(DT)
    speed = np.linalg.norm(s.linear_velocity_mps, axis=1)
    for t in split.waypoint_times_s[1:-1]:
        assert speed[int(round(t / DT))] == pytest.approx(0.05, rel=1e-6)


def test_tool_stops_at_a_corner():
    poses = [Pose((0.05, 0.06, 0.1)), Pose((0.10, 0.06, 0.1)), Pose((0.10, 0.06, 0.05))]
    traj = plan_cartesian(poses, LIM, 0.05, 0.5)
    s = traj.sample(DT)
    k = int(round(traj.waypoint_times_s[1] / DT))
    assert np.linalg.norm(s.linear_velocity_mps[k]) < 1e-9


def test_short_collinear_segments_slow_down_instead_of_overshooting():
    poses = _straight(12, length_m=0.011)  # 1 mm segments: never long enough to reach 0.05 m/s
    s = plan_cartesian(poses, LIM, 0.05, 0.5).sample(DT)
    x = s.position_m[:, 0]
    assert np.all(np.diff(x) >= -1e-12), "the tool must never move backwards along the line"
    assert x[-1] == pytest.approx(poses[-1].position[0], abs=1e-12)


def test_velocity_above_the_cap_is_refused_with_a_record_not_clamped():
    too_fast = "translational speed 0.5 m/s exceeds cartesian.max_velocity_mps"
    with pytest.raises(TrajectoryLimitError, match=too_fast) as e:
        plan_cartesian(_straight(2), LIM, LIM.max_velocity_mps * 2, 0.5)
    (v,) = e.value.violations
    assert (v.check, v.value, v.limit, v.unit) == ("path_speed", 0.5, LIM.max_velocity_mps, "m/s")
    with pytest.raises(ConfigError, match="angular_velocity_radps must be a finite value > 0"):
        plan_cartesian(_straight(2), LIM, 0.05, 0.0)


def test_joint_limit_violations_are_records_and_retiming_follows_them(model, hw_config):
    """Only accelerations over the limit are retimed (gentler ramps); a speed violation is refused."""
    fast = levelling_path(speed_mps=0.25, rot_speed_radps=1.5)
    tight = hw_config.replace(joint_limits=hw_config.joint_limits.replace(acceleration_radps2=(1.0,) * 6))
    plan = plan_skill(fast, tight, model=model)
    assert plan.report.acceleration_scale < 1, "acceleration-only violations must be retimed"
    assert limit_violations(plan.trajectory, tight.joint_limits) == []
    slow = hw_config.replace(joint_limits=hw_config.joint_limits.replace(velocity_radps=(0.3,) * 6))
    with pytest.raises(TrajectoryLimitError) as e:
        plan_skill(fast, slow, model=model)
    assert {v.check for v in e.value.violations} >= {"joint_speed"}
    v = e.value.violations[0]
    assert v.joint in v.message and v.time_s == pytest.approx(v.sample * hw_config.dt_s)


@pytest.mark.parametrize("path", [excavation_path(), levelling_path()], ids=lambda p: p.skill)
def test_plan_skill_joint_trajectory_within_limits_and_on_the_segments(path, model, hw_config):
    plan = plan_skill(path, hw_config, model=model)
    check_limits(plan.trajectory, hw_config.joint_limits)
    r = plan.report
    assert r.max_joint_speed_ratio <= 1 and r.max_joint_acceleration_ratio <= 1
    assert r.max_position_deviation_m < 1e-6 and r.max_rotation_deviation_rad < 1e-6
    assert r.simulated_duration_s <= r.duration_s <= 1.6 * r.simulated_duration_s
    assert r.n_samples == len(plan.trajectory) and plan.trajectory.dt_s == hw_config.dt_s
    assert "simulator" in r.summary()


def test_approach_from_anywhere_goes_over_the_walls_and_passes_safety(model, hw_config):
    guard = SafetyGuard(hw_config, model)
    q_now = np.array(hw_config.home_q_rad) + [0.2, 0.1, -0.1, 0.1, 0.0, 0.3]
    first = plan_skill(excavation_path(), hw_config, q_current=q_now, model=model)
    full = first.full_trajectory()
    np.testing.assert_allclose(full.q[0], q_now)
    np.testing.assert_allclose(full.q[-1], first.trajectory.q[-1])
    assert guard.violations(full) == []
    # From the end of a skill (tool inside the container, below the wall tops) to the next one.
    second = plan_skill(levelling_path(), hw_config, q_current=full.q[-1], model=model)
    assert guard.violations(second.full_trajectory()) == []
    fid = frame_id(model)
    z = [
        (
            se3(hw_config.cell.container.base_T_container).actInv(
                forward_kinematics(model, model.createData(), q, fid)
            )
        ).translation[2]
        for q in second.approach.q[::50]
    ]
    assert max(z) >= hw_config.cell.container.size[2] + hw_config.approach_height_m - 1e-6
    assert z[0] < hw_config.cell.container.size[2], "the second approach starts inside the container"


def test_a_long_approach_keeps_the_tcp_under_the_safety_cap(model, hw_config):
    """From a park pose beside the container: a joint move at a quarter of the joint speeds would
    carry the tool at ~0.35 m/s; the approach slows down to stay under max_tcp_speed_mps."""
    park = Pose((0.12, -0.25, 0.20))  # container frame, 0.31 m beside the centre line: the clear pose
    oMpark = se3(hw_config.cell.container.base_T_container) * se3(park)
    q_park = solve_ik(model, model.createData(), np.array(hw_config.home_q_rad), oMpark, frame_id(model)).q
    plan = plan_skill(excavation_path(), hw_config, q_current=q_park, model=model)
    assert SafetyGuard(hw_config, model).violations(plan.full_trajectory()) == []
    assert plan.report.approach_duration_s > 1.0


def test_park_lifts_out_of_the_container_then_moves_to_the_joint_configuration(model, hw_config):
    """plan_park from the end of a levelling stroke (tool inside the container, turned) to a park
    configuration beside the container: it lifts first, ends exactly there, and passes safety."""
    guard, data = SafetyGuard(hw_config, model), model.createData()
    park = Pose((0.12, -0.25, 0.20))
    oMpark = se3(hw_config.cell.container.base_T_container) * se3(park)
    q_park = solve_ik(model, data, np.array(hw_config.home_q_rad), oMpark, frame_id(model)).q
    end = plan_skill(levelling_path(), hw_config, model=model).trajectory.q[-1]
    path = levelling_path()
    traj = plan_park(end, q_park, path, hw_config, model, data)
    np.testing.assert_array_equal(traj.q[0], end)
    np.testing.assert_allclose(traj.q[-1], q_park, atol=1e-9)
    assert guard.violations(traj) == []
    bMc = se3(hw_config.cell.container.base_T_container)
    z = [bMc.actInv(forward_kinematics(model, data, q, frame_id(model))).translation[2] for q in traj.q]
    top = hw_config.cell.container.size[2] + hw_config.approach_height_m
    lifted = int(np.argmax(np.asarray(z) >= top - 1e-6))
    assert z[0] < hw_config.cell.container.size[2] and lifted > 0  # starts inside, rises straight out
    assert len(plan_park(q_park, q_park, path, hw_config, model, data)) == 1  # already there


def test_plan_from_the_start_configuration_has_no_approach(model, hw_config):
    plan = plan_skill(excavation_path(), hw_config, model=model)
    again = plan_skill(excavation_path(), hw_config, q_current=plan.trajectory.q[0], model=model)
    assert again.approach is None
    np.testing.assert_allclose(again.trajectory.q, plan.trajectory.q, atol=1e-7)


def test_plan_skill_with_container_out_of_reach_raises_ik_error(model):
    cell = HardwareConfig().cell
    far_container = cell.container.replace(base_T_container=Pose((1.2, 0.0, 0.0)))
    far = HardwareConfig(cell=cell.replace(container=far_container))
    with pytest.raises(IKError, match="sample 0"):
        plan_skill(excavation_path(), far, model=model)


def test_plan_skill_reports_joint_limit_violations(model):
    hw_config = HardwareConfig()
    slow = hw_config.replace(joint_limits=hw_config.joint_limits.replace(velocity_radps=(0.05,) * 6))
    with pytest.raises(TrajectoryLimitError, match="speed .* outside the allowed"):
        plan_skill(excavation_path(), slow, model=model)


def test_joint_move_is_rest_to_rest_and_within_limits(hw_config):
    a = np.array(hw_config.home_q_rad)
    traj = plan_joint_move(a, a + [0.5, -0.3, 0.2, 0.1, 0.0, -0.4], hw_config.joint_limits, DT)
    assert limit_violations(traj, hw_config.joint_limits) == []
    np.testing.assert_allclose(traj.qd[[0, -1]], 0.0, atol=1e-3)


def test_joint_trajectory_validates_its_input():
    with pytest.raises(ValueError, match="shape"):
        JointTrajectory(np.zeros((5, 5)), DT)
    with pytest.raises(ValueError, match="dt_s"):
        JointTrajectory(np.zeros((5, 6)), 0.0)
    with pytest.raises(ValueError, match="finite"):
        JointTrajectory(np.full((5, 6), np.nan), DT)
