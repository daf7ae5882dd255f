"""The calibration file is the one place the frames live: the agents' devices take them from it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.devices.config import CameraAgentConfig, RobotAgentConfig
from calibration import write_calibration
from celebi.errors import ConfigError
from celebi.geometry import Pose
from hw.safety import SafetyGuard


@pytest.fixture
def calibrated(tmp_path):
    path = tmp_path / "lab-cell.toml"
    write_calibration(path, "hand_eye", Pose((0.43, 0.01, 0.61), (3.1, 0.02, 0.0)),
                      {"method": "park", "residuals": {"reprojection_rms_px": 0.2}, "views": 10})
    write_calibration(path, "tcp", Pose((0.001, 0.0, 0.181), (3.141592653589793, 0.0, 0.0)),
                      {"method": "pivot", "residuals": {"rms_m": 2e-4}, "views": 6})
    write_calibration(path, "container", Pose((0.302, -0.061, 0.001), (0.0, 0.0, 0.004)),
                      {"method": "ransac", "residuals": {"plane_sigma_m": 1e-3}, "views": 1})
    return path


@pytest.mark.parametrize("driver", ["realsense", "zivid"])
def test_a_real_camera_reports_the_calibrated_mount_and_refuses_its_own_copy(calibrated, driver):
    agent = CameraAgentConfig(driver=driver, cell=str(calibrated))
    hardware = agent.hardware()
    pose = agent.device(hardware).config.pose
    mount = Pose((0.43, 0.01, 0.61), (3.1, 0.02, 0.0))
    assert pose.parent_T_camera == hardware.cell.camera.base_T_camera == mount
    assert pose.parent_frame == "base" and pose.source.startswith("hand-eye calibration")
    assert "(park)" in pose.source
    own_pose = {driver: {"pose": {"source": "configured"}}}
    own = CameraAgentConfig(driver=driver, cell=str(calibrated), **own_pose)
    with pytest.raises(ConfigError, match=rf"\[{driver}\] pose: the camera's pose is the cell's"):
        own.device(hardware)


def test_a_nominal_cells_camera_says_it_is_nominal_not_uncalibrated():
    agent = CameraAgentConfig(driver="realsense")
    pose = agent.device(agent.hardware()).config.pose
    assert pose.parent_T_camera is not None and pose.source.startswith("configured (the cell's nominal")


def test_the_ur5e_sends_the_cells_tcp_and_the_guard_plans_in_the_calibrated_container(calibrated):
    agent = RobotAgentConfig(cell=str(calibrated))
    hardware = agent.hardware()
    ur5e = agent.device(hardware).config
    assert ur5e.tcp == Pose((0.001, 0.0, 0.181), (3.141592653589793, 0.0, 0.0))
    # the payload: the cell's shovel mass, its centre of mass (tool frame) in the flange frame
    mass, cog = ur5e.payload
    assert mass == hardware.cell.shovel.mass_kg > 0
    np.testing.assert_allclose(cog, ur5e.tcp.apply(hardware.cell.shovel.mass_centre_m), atol=1e-12)
    for key in ("tcp", "payload"):
        with pytest.raises(ConfigError, match=rf"\[ur5e\] {key}: what is sent to the controller"):
            RobotAgentConfig(cell=str(calibrated), ur5e={"host": "h", key: 1}).device(hardware)
    assert SafetyGuard(hardware).config.cell.container.base_T_container == Pose((0.302, -0.061, 0.001),
                                                                                (0.0, 0.0, 0.004))


def test_a_new_calibration_file_starts_from_the_cell_the_agents_run(tmp_path):
    """A cell file lies over the default cell only: a new calibration file copies the tables of a
    user's cell TOML (or a packaged cell) it did not start as."""
    from agents.calibrate import CalibrationRun
    from agents.transport.zenoh_config import ZenohSettings
    from celebi.cell import load_cell

    own = tmp_path / "lab.toml"
    own.write_text("[container]\nsize = [0.3, 0.15, 0.1]\n")
    for cell, size in ((str(own), (0.3, 0.15, 0.1)), ("paper", load_cell("paper").container.size)):
        file = tmp_path / f"calibrated-{Path(cell).stem}.toml"
        run = CalibrationRun(ZenohSettings(), "celebi/x", cell, file, tmp_path / "report")
        written = write_calibration(file, "tcp", Pose((0.0, 0.0, 0.181)), {"method": "pivot"},
                                    base=run.base_tables())
        assert written.container.size == size
    same = CalibrationRun(ZenohSettings(), "celebi/x", str(own), own, tmp_path / "report")
    assert same.base_tables() == {}, "a file calibrated in place keeps its own tables"
