"""The simulated UR5e, depth camera and world (``python -m pytest tests/sim_mocks -q -p no:xdist``)."""

from __future__ import annotations

import os

import numpy as np
import psutil
import pytest

from agents.sim_cell import free_port
from celebi.geometry import Pose
from celebi.perception import default_grid, height_map_from_points
from celebi.sim.kinematics import controls_from_poses, resample_indices, substep_poses
from hw.config import HardwareConfig
from hw.errors import ProtectiveStopError
from hw.trajectory import JointTrajectory, limit_violations, plan_joint_move
from sim_mocks import SimDepthCamera, SimDepthCameraConfig, SimUR5e, SimUR5eConfig, load_sim_config
from sim_mocks.config import TruthConfig
from sim_mocks.stopping import controlled_stop


def _sim(**camera):
    """The packaged simulated hardware on a free port, its cell's true frames the nominal ones."""
    base = load_sim_config()
    return base.model_copy(
        update={
            "world": base.world.model_copy(update={"address": f"127.0.0.1:{free_port()}"}),
            "camera": base.camera.model_copy(update=camera),
            "truth": TruthConfig(),
        }
    )


def _lattice(top_m, spacing=0.01, size=(0.24, 0.12)):
    """Particle centres on a lattice filling the floor up to ``top_m(x)`` (a callable or a number)."""
    xs = np.arange(spacing / 2, size[0], spacing)
    ys = np.arange(spacing / 2, size[1], spacing)
    pts = [
        (x, y, z)
        for x in xs
        for y in ys
        for z in np.arange(spacing / 2, (top_m(x) if callable(top_m) else top_m) + 1e-9, spacing)
    ]
    return np.array(pts)


def _heights(camera: SimDepthCamera, particles, spacing=0.01, seed=0, container_T_tool=None):
    hw = camera.config.hardware
    pts = camera.render(particles, spacing, np.random.default_rng(seed), container_T_tool)
    cMcam = np.linalg.inv(hw.cell.container.base_T_container.matrix()) @ camera.config.base_T_camera.matrix()
    return pts, height_map_from_points(pts @ cMcam[:3, :3].T + cMcam[:3, 3], default_grid())


def test_camera_renders_a_flat_surface_at_its_height_from_the_cells_mount():
    camera = SimDepthCamera(SimDepthCameraConfig(sim=_sim(depth_noise_m=0.0, missing_fraction=0.0)))
    top = 0.045  # lattice of 1 cm: top particle centres at 0.045, surface half a spacing above
    pts, hm = _heights(camera, _lattice(top))
    assert camera.pose.parent_T_camera == HardwareConfig().cell.camera.base_T_camera
    assert hm.filled_fraction < 0.02
    np.testing.assert_allclose(np.median(hm.heights), top + 0.005, atol=5e-4)
    # camera frame: z forward from a camera 0.6 m above the floor, so depth ≈ 0.6 − 0.05
    assert abs(float(np.median(pts[:, 2])) - (0.6 - top - 0.005)) < 1e-3


def test_camera_noise_and_missing_pixels_follow_the_config():
    clean = SimDepthCamera(SimDepthCameraConfig(sim=_sim(depth_noise_m=0.0, missing_fraction=0.0)))
    noisy = SimDepthCamera(SimDepthCameraConfig(sim=_sim(depth_noise_m=0.002, missing_fraction=0.25)))
    x = _lattice(0.045)
    p0, _ = _heights(clean, x)
    p1, _ = _heights(noisy, x)
    assert abs(len(p1) / len(p0) - 0.75) < 0.02
    assert 0.0015 < float(np.std(p1[:, 2] - np.median(p1[:, 2]))) < 0.0025
    # unbiased: the camera looks straight down from 0.6 m, so container z = 0.6 − camera-frame depth
    np.testing.assert_allclose(np.median(0.6 - p1[:, 2]), 0.05, atol=3e-4)


def test_camera_sees_a_step_where_it_is():
    camera = SimDepthCamera(SimDepthCameraConfig(sim=_sim(depth_noise_m=0.0005)))
    _, hm = _heights(camera, _lattice(lambda x: 0.045 if x < 0.12 else 0.025))
    xs, _ = hm.grid.cell_centres()
    profile = np.median(hm.heights, axis=1)
    assert np.all(np.abs(profile[xs < 0.10] - 0.05) < 1.5e-3)
    assert np.all(np.abs(profile[xs > 0.14] - 0.03) < 1.5e-3)


def test_camera_sees_the_shovel_over_the_soil_and_not_once_it_is_out_of_view():
    camera = SimDepthCamera(SimDepthCameraConfig(sim=_sim(depth_noise_m=0.0, missing_fraction=0.0)))
    x = _lattice(0.045)
    _, bare = _heights(camera, x)
    over = Pose((0.12, 0.06, 0.08)).matrix()  # neutral: blade upright, its tip 3 cm above the soil
    _, seen = _heights(camera, x, container_T_tool=over)
    shovel = camera.config.hardware.cell.shovel
    # from above, the top of the solid: the back plate at the blade's length above the tip
    top = 0.08 + shovel.blade_length + shovel.thickness / 2
    raised = seen.heights > bare.heights + 0.01
    assert 0.8 * (0.02 * 0.06) / 0.005**2 <= raised.sum() <= 1.6 * (0.024 * 0.06) / 0.005**2
    np.testing.assert_allclose(seen.heights.max(), top, atol=2e-3)
    xs, ys = seen.grid.cell_centres()
    ix, iy = np.nonzero(raised)
    assert np.all(np.abs(xs[ix] - 0.13) < 0.02) and np.all(np.abs(ys[iy] - 0.06) < 0.035)
    np.testing.assert_array_equal(seen.heights[~raised], bare.heights[~raised])
    # parked at the robot agent's default camera-clear pose, the shovel is out of the picture
    from agents.devices.config import CameraClearConfig

    _, clear = _heights(camera, x, container_T_tool=CameraClearConfig().pose.matrix())
    np.testing.assert_array_equal(clear.heights, bare.heights)


def test_dropped_capture_is_a_timeout():
    sim = _sim()
    sim = sim.model_copy(
        update={
            "camera": sim.camera.model_copy(
                update={"faults": sim.camera.faults.model_copy(update={"drop_every_n": 1})}
            )
        }
    )
    with (
        SimDepthCamera(SimDepthCameraConfig(sim=sim)) as camera,
        pytest.raises(TimeoutError, match="injected"),
    ):
        camera.capture()


def test_controls_from_poses_replay_the_poses_in_the_simulator_convention():
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    poses = np.stack([np.eye(4)] * 6)
    for k in range(6):
        poses[k, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
        poses[k, :3, 3] = rng.normal(0, 0.05, 3)
    u = controls_from_poses(poses)
    P, R = substep_poses(poses[0, :3, 3], Rotation.from_matrix(poses[0, :3, :3]).as_rotvec(), u, 4)
    np.testing.assert_allclose(P[::4], poses[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(R[::4], poses[:, :3, :3], atol=1e-12)
    np.testing.assert_array_equal(resample_indices(12, 0.002, 0.01), [0, 5, 10, 11])


@pytest.fixture(scope="module")
def robot():
    r = SimUR5e(SimUR5eConfig(sim=_sim()))
    r.connect()
    try:
        yield r
    finally:
        r.close()


def test_the_world_runs_at_its_configured_niceness_whatever_its_parents(robot):
    """Absolute, not added to the parent's: under `nice -n 5` the world must not sink below other nice-10
    jobs (it lagged minutes behind the robot at load 10 when it did)."""
    world = psutil.Process(robot._world_proc.pid)
    assert world.nice() == max(robot.config.sim.world.nice, os.nice(0))


def test_robot_follows_the_trajectory_in_time(robot):
    q0 = robot.joint_positions()
    hw = robot.config.hardware
    traj = plan_joint_move(q0, q0 + np.array([0.05, -0.03, 0.02, 0, 0, 0.05]), hw.joint_limits, hw.dt_s)
    result = robot.execute(traj)
    assert result.samples_sent == len(traj) and result.status.value == "completed"
    assert result.duration_s >= traj.duration_s  # never ahead of the trajectory's own clock
    np.testing.assert_array_equal(robot.joint_positions(), traj.q[-1])
    back = plan_joint_move(traj.q[-1], q0, hw.joint_limits, hw.dt_s)
    robot.execute(back)
    np.testing.assert_allclose(robot.joint_positions(), q0, atol=1e-12)


def _long_move(q0, hw):
    return plan_joint_move(q0, q0 + np.array([0.6, -0.4, 0.3, 0.5, 0.2, 0.7]), hw.joint_limits, hw.dt_s)


@pytest.mark.parametrize("where", [0.1, 0.5, 0.97])
def test_a_controlled_stop_ramps_the_velocities_down_within_the_limits_on_the_path(where):
    hw = HardwareConfig()
    traj = _long_move(np.array(load_sim_config().robot.start_q_rad), hw)
    k = int(where * (len(traj) - 1))
    limits = hw.joint_limits
    ramp = controlled_stop(traj, k, 2.0, limits.acceleration_radps2)
    full = JointTrajectory(np.vstack([traj.q[: k + 1], ramp.q[1:]]), hw.dt_s)
    assert limit_violations(full, limits) == []  # continuous positions, speeds and accelerations in limits
    np.testing.assert_array_equal(ramp.q[0], traj.q[k])
    speed = np.abs(ramp.qd).max(axis=1)
    assert speed[-1] < 1e-9 and np.all(np.diff(speed[1:]) <= 1e-9)  # ramps down monotonically to rest
    # it brakes at 2 rad/s² along the path (the path's own acceleration adds to it or takes from it),
    # so it takes about v0 / 2 rad/s², unless the path ends first; a dead stop would take 0 s
    v0 = float(np.abs(traj.qd[k]).max())
    remaining = traj.duration_s - k * hw.dt_s
    assert min(0.9 * v0 / 2.0, remaining) - 0.01 <= ramp.duration_s <= min(2 * v0 / 2.0, remaining) + 0.01
    # every sample lies on the planned path: between two consecutive samples of the trajectory
    nearest = np.min(np.linalg.norm(ramp.q[:, None, :] - traj.q[None, k:, :], axis=2), axis=1)
    step = float(np.linalg.norm(np.diff(traj.q, axis=0), axis=1).max())
    assert nearest.max() <= step


def test_stop_decelerates_the_arm_along_the_path_before_execute_returns(robot):
    hw = robot.config.hardware
    q0 = robot.joint_positions()
    traj = _long_move(q0, hw)
    k = len(traj) // 2
    result = robot.execute(traj, progress=lambda p: robot.stop() if p.sample_index == k else None)
    assert result.status.value == "aborted" and result.samples_sent == k + 1
    brake = robot.config.sim.robot.stop_deceleration_radps2
    ramp = controlled_stop(traj, k, brake, hw.joint_limits.acceleration_radps2)
    assert len(ramp) > 50  # ~0.4 s from 0.79 rad/s at 2 rad/s²: not a dead stop
    np.testing.assert_array_equal(robot.joint_positions(), ramp.q[-1])
    np.testing.assert_array_equal(robot.joint_velocities(), np.zeros(6))
    assert result.duration_s >= (k + len(ramp) - 1) * hw.dt_s
    robot.execute(plan_joint_move(robot.joint_positions(), q0, hw.joint_limits, hw.dt_s))


def test_protective_stop_fault_decelerates_and_blocks_motion_until_unlocked(robot):
    sim = robot.config.sim
    faulty = sim.model_copy(
        update={
            "robot": sim.robot.model_copy(
                update={"faults": sim.robot.faults.model_copy(update={"protective_stop_after_samples": 120})}
            )
        }
    )
    arm = SimUR5e(SimUR5eConfig(sim=faulty, spawn_world=False))  # the same world as `robot`
    arm.connect()
    try:
        hw = arm.config.hardware
        q0 = arm.joint_positions()
        traj = _long_move(q0, hw)
        with pytest.raises(ProtectiveStopError, match="injected"):
            arm.execute(traj)
        assert arm.status().protective_stop and not arm.status().ready
        brake = faulty.robot.stop_deceleration_radps2
        ramp = controlled_stop(traj, 118, brake, hw.joint_limits.acceleration_radps2)
        np.testing.assert_array_equal(arm.joint_positions(), ramp.q[-1])  # decelerated (stop category 2)
        with pytest.raises(ProtectiveStopError):
            arm.execute(plan_joint_move(arm.joint_positions(), q0, hw.joint_limits, hw.dt_s))
        arm.unlock_protective_stop()
        assert (
            arm.execute(plan_joint_move(arm.joint_positions(), q0, hw.joint_limits, hw.dt_s)).samples_sent > 0
        )
    finally:
        arm.close()


def test_a_render_of_an_unchanged_scene_is_reused_and_a_changed_one_is_rendered_anew(monkeypatch):
    """The preview renders a world at rest every second: the same particles and tool pose give the
    same points without the surface computed again; other particles, or the shovel moved into view,
    give a fresh camera's points."""
    import sim_mocks.sim_camera as sim_camera

    made = []
    heights = sim_camera.SoilSurface.heights
    monkeypatch.setattr(sim_camera.SoilSurface, "heights", lambda self, x: made.append(1) or heights(self, x))
    camera = SimDepthCamera(SimDepthCameraConfig(sim=_sim(depth_noise_m=0.0, missing_fraction=0.0)))
    flat, higher = _lattice(0.045), _lattice(0.055)
    first = camera.render(flat, 0.01, np.random.default_rng(0))
    np.testing.assert_array_equal(camera.render(flat.copy(), 0.01, np.random.default_rng(0)), first)
    assert len(made) == 1
    moved = camera.render(higher, 0.01, np.random.default_rng(0))
    fresh = SimDepthCamera(SimDepthCameraConfig(sim=_sim(depth_noise_m=0.0, missing_fraction=0.0)))
    np.testing.assert_array_equal(moved, fresh.render(higher, 0.01, np.random.default_rng(0)))
    assert len(made) == 3 and np.median(first[:, 2]) - np.median(moved[:, 2]) > 0.005  # 1 cm nearer
    over = Pose((0.12, 0.06, 0.08)).matrix()  # the shovel upright, its tip 3 cm above the soil
    shovel = camera.render(higher, 0.01, np.random.default_rng(0), over)
    np.testing.assert_array_equal(shovel, fresh.render(higher, 0.01, np.random.default_rng(0), over))
    assert len(made) == 5 and np.min(shovel[:, 2]) < np.min(moved[:, 2]) - 0.02  # the shovel is nearer
