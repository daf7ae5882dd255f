"""RealSense and Zivid drivers against faithful fakes of pyrealsense2 and zivid."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from fakes import pyrealsense2 as fake_rs

from celebi.cell import load_cell
from celebi.geometry import Pose
from hw.cameras.realsense import RealSenseCamera, RealSenseCameraConfig
from hw.cameras.zivid import ZividCamera, ZividCameraConfig
from hw.errors import (
    ConfigError,
    ConnectionLostError,
    DeviceNotConnectedError,
    HardwareError,
    MissingDriverError,
)
from hw.protocols import CameraPose, PointCloud


def test_realsense_missing_sdk_message(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(MissingDriverError, match=r"pyrealsense2.*pip install 'celebi\[realsense\]'"):
        RealSenseCamera(RealSenseCameraConfig()).connect()


def test_zivid_missing_sdk_message_says_the_native_sdk_is_needed(monkeypatch):
    monkeypatch.setitem(sys.modules, "zivid", None)
    with pytest.raises(MissingDriverError, match=r"celebi\[zivid\].*native SDK"):
        ZividCamera(ZividCameraConfig()).connect()


def test_realsense_capture_gives_metric_points_without_invalid_pixels(realsense_device):
    pose = CameraPose(source="configured", parent_frame="base", parent_T_camera=Pose())
    cfg = RealSenseCameraConfig(width=64, height=48, fps=15, warmup_frames=3, pose=pose)
    with RealSenseCamera(cfg) as cam:
        assert realsense_device.started_with == {"width": 64, "height": 48, "fps": 15, "serial": None}
        assert realsense_device.frames_delivered == 3  # warm-up frames dropped
        pc = cam.capture()
    assert realsense_device.stopped and not cam.is_connected
    assert len(pc) == 48 * 56  # the 8 columns without depth are dropped
    np.testing.assert_allclose(pc.points_m[:, 2], 0.5)
    assert pc.frame_id == "realsense_depth" and pc.pose.source == "configured"
    assert pc.device_timestamp_s == pytest.approx((1000 + 4 * 1000 / 30) / 1000)
    assert pc.timestamp_s > 1.7e9
    cell = load_cell()
    np.testing.assert_allclose(pc.in_container_frame(cell),
                               cell.container.base_T_container.inverse().apply(pc.points_m), atol=1e-7)


def test_realsense_timeout_is_a_timeout_error(realsense_device):
    realsense_device.frames_until_timeout = 2
    cam = RealSenseCamera(RealSenseCameraConfig(width=64, height=48, warmup_frames=2, timeout_ms=50))
    cam.connect()
    with pytest.raises(TimeoutError, match="timeout_ms=50"):
        cam.capture()
    cam.close()


def test_realsense_without_device_is_a_connection_error(realsense_device):
    realsense_device.present = False
    with pytest.raises(ConnectionError, match="No device connected"):
        RealSenseCamera(RealSenseCameraConfig(width=64, height=48)).connect()


def test_realsense_config_validation():
    with pytest.raises(ConfigError, match=r"fps: Input should be greater than or equal to 1"):
        RealSenseCameraConfig(fps=0)
    with pytest.raises(ConfigError, match=r"fps: Input should be a valid integer"):
        RealSenseCameraConfig(fps=30.5)


def test_camera_pose_from_the_cells_mount_maps_points_into_the_container_frame():
    """A point 0.5 m along the nominal camera's optical axis lands where the container's frame,
    computed independently from the two poses, puts it; a pose given in the container frame is
    used as it is."""
    cell = load_cell()
    mount, base_T_container = cell.camera.base_T_camera, cell.container.base_T_container
    pose = CameraPose(source="configured", parent_T_camera=mount)
    pc = PointCloud(points_m=np.array([[0.0, 0.0, 0.5]]), timestamp_s=0.0, frame_id="cam", pose=pose)
    expected = np.linalg.solve(base_T_container.matrix(), mount.matrix() @ [0.0, 0.0, 0.5, 1.0])[:3]
    np.testing.assert_allclose(pc.in_container_frame(cell), [expected], atol=1e-6)
    np.testing.assert_allclose(pc.container_T_camera(cell).matrix(), cell.container_T_camera().matrix(),
                               atol=1e-12)  # the nominal mount, the default of the cell's transform
    in_container = CameraPose(source="calibrated", parent_frame="container", parent_T_camera=Pose())
    pc2 = PointCloud(points_m=pc.points_m, timestamp_s=0.0, frame_id="cam", pose=in_container)
    np.testing.assert_allclose(pc2.in_container_frame(cell), pc.points_m, atol=1e-7)
    with pytest.raises(ConfigError, match=r"parent_frame: Input should be 'base' or 'container'"):
        CameraPose(parent_frame="world")


def test_zivid_capture_converts_mm_to_m_and_drops_nan(zivid_device):
    with ZividCamera(ZividCameraConfig(serial_number="2020C0DE")) as cam:
        pc = cam.capture()
        with pytest.raises(ValueError, match="uncalibrated"):
            pc.in_container_frame(load_cell())
    assert len(pc) == 5 * 8  # first row NaN
    np.testing.assert_allclose(pc.points_m[:, 2], 0.6)
    np.testing.assert_allclose(pc.points_m[:, 0].max(), 0.014, rtol=1e-6)
    assert pc.device_timestamp_s is not None
    assert zivid_device.released == ["camera.disconnect", "camera.release", "application.release"]


def test_zivid_wrong_serial_and_failed_capture(zivid_device):
    with pytest.raises(ConnectionError, match="No camera found"):
        ZividCamera(ZividCameraConfig(serial_number="nope")).connect()
    assert "application.release" in zivid_device.released
    cam = ZividCamera(ZividCameraConfig())
    with pytest.raises(DeviceNotConnectedError):
        cam.capture()
    cam.connect()
    zivid_device.fail_capture = True
    with pytest.raises(ConnectionLostError, match="capture failed"):
        cam.capture()
    cam.close()


def test_zivid_settings_file_must_exist(tmp_path):
    with pytest.raises(ConfigError, match="settings_path"):
        ZividCameraConfig(settings_path=tmp_path / "missing.yml")


def test_realsense_image_is_the_left_infrared_imager_without_the_projectors_dots(monkeypatch):
    """The board in a RealSense's infrared image is found where the depth frame's intrinsics put it,
    with the projector switched off for the image and on again after (its dots would hide the board)."""
    from calibration import board_pose, detect_board
    from calibration.hand_eye import pose_difference
    from calibration.plan import hand_eye_poses
    from sim_mocks import SimDepthCamera, SimDepthCameraConfig, load_sim_config

    sim = load_sim_config()
    sim = sim.model_copy(update={"camera": sim.camera.model_copy(update=dict(
        width_px=640, height_px=480, fx_px=420.0, fy_px=420.0, image_noise=1.0))})
    scene = SimDepthCamera(SimDepthCameraConfig(sim=sim))  # renders what the imager sees
    container_T_tool = hand_eye_poses(scene.config.hardware.cell, 3)[1].matrix()
    dev = fake_rs.FakeRealSenseDevice(depth_mm=np.full((480, 640), 500, dtype=np.uint16),
                                      infrared=scene.render_image(container_T_tool, np.random.default_rng(0)))
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_rs.make_module(dev))
    with RealSenseCamera(RealSenseCameraConfig(width=640, height=480, warmup_frames=0)) as cam:
        assert dev.infrared_started
        image = cam.capture_image()
        assert dev.emitter == 1.0, "the projector is on again for the depth captures"
    assert image.frame_id == "realsense_depth" and image.intrinsics.matrix()[0, 0] == 420.0
    det = detect_board(image.pixels, scene.config.hardware.cell.board)
    pose = board_pose(det, image.intrinsics)
    truth = np.linalg.inv(scene._container_T_camera()) @ scene._container_T_board(container_T_tool)
    assert len(det) == 12 and pose_difference(pose.camera_T_board, truth)[0] < 2.0
    no_ir = RealSenseCamera(RealSenseCameraConfig(width=640, height=480, warmup_frames=0, infrared=False))
    with no_ir, pytest.raises(HardwareError, match="infrared = false"):
        no_ir.capture_image()


def test_zivid_image_is_the_2d_3d_captures_colour_on_the_clouds_pixels(monkeypatch):
    """The board in a Zivid's 2D+3D colour is found where the SDK's intrinsics of the cloud's pixels
    put it; the settings gain a 2D acquisition when they had none."""
    from fakes import zivid as fake_zivid

    from calibration import board_pose, detect_board
    from calibration.hand_eye import pose_difference
    from calibration.plan import hand_eye_poses
    from sim_mocks import SimDepthCamera, SimDepthCameraConfig, load_sim_config

    sim = load_sim_config()
    sim = sim.model_copy(update={"camera": sim.camera.model_copy(update=dict(
        width_px=640, height_px=480, fx_px=420.0, fy_px=420.0, image_noise=1.0))})
    scene = SimDepthCamera(SimDepthCameraConfig(sim=sim))
    container_T_tool = hand_eye_poses(scene.config.hardware.cell, 3)[2].matrix()
    grey = scene.render_image(container_T_tool, np.random.default_rng(1))
    dev = fake_zivid.FakeZividDevice(xyz_mm=np.full((480, 640, 3), 600.0, dtype=np.float32),
                                     rgba=np.dstack([grey, grey, grey, np.full_like(grey, 255)]))
    fake_zivid.install_submodules(monkeypatch, fake_zivid.make_module(dev))
    with ZividCamera(ZividCameraConfig()) as cam:
        image = cam.capture_image()
        assert cam._settings.color is not None
    assert image.frame_id == "zivid" and image.intrinsics.width_px == 640
    det = detect_board(image.pixels, scene.config.hardware.cell.board)
    pose = board_pose(det, image.intrinsics)
    truth = np.linalg.inv(scene._container_T_camera()) @ scene._container_T_board(container_T_tool)
    assert len(det) == 12 and pose_difference(pose.camera_T_board, truth)[0] < 2.0
