"""The container fit's checks, the pivot TCP, and the one calibration file the agents read."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration import CalibrationError, ContainerSettings, fit_container, solve_pivot, write_calibration
from calibration.plan import pivot_poses
from celebi.cell import load_cell
from celebi.errors import ConfigError
from celebi.geometry import Pose


def _plane_points(n=20000, size=(0.24, 0.12), height=0.05, noise=0.0005, seed=0, base=None):
    """A flat surface filling the container (no rim), in the base frame of ``base`` (container pose)."""
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(0, size[0], n), rng.uniform(0, size[1], n),
                           height + rng.normal(0, noise, n)])
    return (base or load_cell().container.base_T_container).apply(pts)


def test_without_a_rim_the_floor_comes_from_the_given_surface_height_or_the_check_names_it():
    cell = load_cell()
    true = cell.container.base_T_container @ Pose((0.002, 0.001, 0.0), (0.0, 0.0, 0.004))
    pts = _plane_points(base=true)
    with pytest.raises(CalibrationError, match="'floor' failed: no rim"):
        fit_container(pts, cell)
    result = fit_container(pts, cell, ContainerSettings(surface_height_m=0.05))
    d = np.linalg.inv(result.base_T_container) @ true.matrix()
    assert np.linalg.norm(d[:3, 3]) < 1e-3 and Rotation.from_matrix(d[:3, :3]).magnitude() < np.radians(0.2)
    assert result.rim_points == 0


def test_a_container_of_another_size_or_a_rough_surface_fails_its_check():
    cell = load_cell()
    with pytest.raises(CalibrationError, match="'container_size' failed: inner length measured 2[0-9]{2}"):
        fit_container(_plane_points(size=(0.21, 0.12)), cell, ContainerSettings(surface_height_m=0.05))
    with pytest.raises(CalibrationError, match="'plane_sigma_m' failed"):
        fit_container(_plane_points(noise=0.004), cell, ContainerSettings(surface_height_m=0.05))
    with pytest.raises(CalibrationError, match="'points' failed"):
        fit_container(_plane_points(n=100), cell)


def _pivot_flanges(flange_T_tool: Pose, point, noise_m=0.0, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for pose in pivot_poses(point, n=8, tilt_deg=25.0):
        base_T_tool = Pose((0.42, 0.0, 0.15)) @ pose  # the tip at the point, the tool tilted
        T = (base_T_tool @ flange_T_tool.inverse()).matrix()
        T[:3, 3] += rng.normal(0.0, noise_m, 3)
        out.append(T)
    return out


def test_pivot_recovers_the_tcp_with_its_residual_and_checks_it_against_the_cad():
    cad = load_cell().shovel.flange_T_tool
    true = Pose((0.0015, -0.001, 0.1825), cad.rotvec)  # the shovel sits 2.6 mm off its drawing
    result = solve_pivot(_pivot_flanges(true, (0.0, 0.0, 0.0), noise_m=0.0001), cad)
    np.testing.assert_allclose(result.flange_T_tool.position, true.position, atol=5e-4)
    assert result.flange_T_tool.rotvec == cad.rotvec
    assert 2.0e-3 < result.cad_difference_m < 3.2e-3 and result.rms_m < 3e-4
    np.testing.assert_allclose(result.pivot_point_m, (0.42, 0.0, 0.15), atol=5e-4)
    with pytest.raises(CalibrationError, match="'cad_difference_m' failed: the measured TCP is 12.0 mm"):
        solve_pivot(_pivot_flanges(Pose((0.0, 0.0, 0.192), cad.rotvec), (0, 0, 0)), cad)
    flanges = _pivot_flanges(true, (0, 0, 0))
    flanges[3][:3, 3] += (0.004, 0.0, 0.0)  # one pose whose tip was off the point
    with pytest.raises(CalibrationError, match="pivot_residual_m"):
        solve_pivot(flanges, cad)
    with pytest.raises(CalibrationError, match="pose_diversity"):
        solve_pivot([flanges[0]] * 5, cad)


def test_the_calibration_file_is_a_cell_file_that_gathers_each_calibration(tmp_path):
    path = tmp_path / "lab-cell.toml"
    mount = Pose((0.43, 0.01, 0.61), (3.1, 0.02, 0.0))
    write_calibration(path, "hand_eye", mount, {"method": "park", "residuals": {"rms_px": 0.21}, "views": 11})
    container = Pose((0.301, -0.058, 0.001), (0.0, 0.0, 0.003))
    cell = write_calibration(path, "container", container, {"method": "ransac", "residuals": {"rms_m": 4e-4}})
    assert cell == load_cell(path) and cell.digest() == load_cell(path).digest() != load_cell().digest()
    assert cell.camera.base_T_camera == mount and cell.container.base_T_container == container
    assert cell.shovel == load_cell().shovel, "what was not measured is the default cell's"
    record = cell.calibration["hand_eye"]
    assert record.residuals == {"rms_px": 0.21} and record.views == 11
    source = cell.camera_pose_source()
    assert source.startswith("hand-eye calibration 20") and "(park)" in source
    text = path.read_text()
    assert text.startswith("# Calibration of a Celebi cell") and "[calibration.container]" in text
    before = path.read_text()
    with pytest.raises(ConfigError, match="position must be finite"):
        write_calibration(path, "hand_eye", Pose((np.nan, 0, 0)), {"method": "x"})
    assert path.read_text() == before, "a failed write leaves the file as it was"
