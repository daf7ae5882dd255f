"""Calibration against the simulated camera: its truth differs from the cell, the solvers find the truth.

The images and clouds are rendered directly (no world process, no Taichi): the board at the
hand-eye plan's poses, a flat-filled container with its walls.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibration import HandEyeView, board_pose, detect_board, fit_container, solve_hand_eye
from calibration.hand_eye import pose_difference
from calibration.plan import hand_eye_poses
from sim_mocks import SimDepthCamera, SimDepthCameraConfig, load_sim_config


def _camera(**settings) -> SimDepthCamera:
    sim = load_sim_config()  # the packaged sim: its truth is off the cell by ~1 cm and 2°
    return SimDepthCamera(SimDepthCameraConfig(sim=sim.model_copy(
        update={"camera": sim.camera.model_copy(update=settings)})))


def _flat_soil(top_m: float = 0.05, spacing: float = 0.005, size=(0.24, 0.12)) -> np.ndarray:
    axes = [np.arange(spacing / 2, s, spacing) for s in (*size, top_m)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


@pytest.fixture(scope="module")
def camera_views():
    """Eight rendered views of the board (960 × 540, a D435-like field of view) and their tool poses."""
    camera = _camera(width_px=960, height_px=540, fx_px=690.0, fy_px=690.0)
    cell = camera.config.hardware.cell
    base_T_container = cell.container.base_T_container.matrix()  # what the robot believes
    truth_T = camera.truth.base_T_container.matrix()
    views = []
    for i, pose in enumerate(hand_eye_poses(cell, 8)):
        # the robot puts the tool where the *true* world has it; it reports its pose in the base
        # frame (forward kinematics do not depend on the container): base_T_tool
        base_T_tool = base_T_container @ pose.matrix()
        container_T_tool = np.linalg.inv(truth_T) @ base_T_tool  # the world's container frame
        image = camera.render_image(container_T_tool, np.random.default_rng(i))
        det = detect_board(image, cell.board)
        views.append(HandEyeView(f"view-{i}", base_T_tool, det, board_pose(det, camera.intrinsics)))
    return camera, views


def test_the_simulated_image_shows_the_board_where_the_truth_puts_it(camera_views):
    camera, views = camera_views
    cell = camera.config.hardware.cell
    assert camera.pose.parent_T_camera == cell.camera.base_T_camera, "it reports the cell's mount"
    mm, deg = pose_difference(camera.truth.base_T_camera.matrix(), cell.camera.base_T_camera.matrix())
    assert 8.0 < mm < 12.0 and 1.5 < deg < 2.5, "the packaged sim's mount is off by ~1 cm and 2°"
    for v in views:
        assert len(v.detection) == 12 and v.pose.rms_px < 0.8
        truth = (camera.truth.base_T_camera.inverse().matrix() @ v.base_T_tool
                 @ camera.truth.tool_T_board.matrix())
        mm, deg = pose_difference(v.pose.camera_T_board, truth)
        assert mm < 1.5 and deg < 2.0, (v.name, mm, deg)  # one view: PnP rotation of a frontal board is loose


def test_hand_eye_on_rendered_views_recovers_the_true_mount_within_2_mm_and_half_a_degree(camera_views):
    camera, views = camera_views
    result = solve_hand_eye(views, camera.intrinsics)
    mm, deg = pose_difference(result.base_T_camera, camera.truth.base_T_camera.matrix())
    assert mm < 2.0 and deg < 0.5, (mm, deg)
    mm, deg = pose_difference(result.tool_T_board, camera.truth.tool_T_board.matrix())
    assert mm < 2.0 and deg < 0.5, (mm, deg)
    assert result.rms_px < 0.5 and not any(v.rejected for v in result.views)


def test_the_container_frame_from_a_cloud_of_the_flat_filled_container():
    camera = _camera(wall_thickness_m=0.008)
    cell = camera.config.hardware.cell
    points = camera.render(_flat_soil(), 0.005, np.random.default_rng(0))
    result = fit_container(camera.truth.base_T_camera.apply(points), cell)  # a calibrated camera
    truth = camera.truth.base_T_container.matrix()
    before = pose_difference(cell.container.base_T_container.matrix(), truth)
    after = pose_difference(result.base_T_container, truth)
    assert before[0] > 3.0, "the packaged sim's container is a few mm off the cell's"
    assert after[0] < 2.0 and after[1] < 0.5, after
    assert result.rim_points > 500 and result.floor_from.startswith("rim")
    np.testing.assert_allclose(result.size_m, cell.container.size[:2], atol=2e-3)
    assert result.surface_height_m == pytest.approx(0.05, abs=1e-3) and result.plane_sigma_m < 1e-3
