"""Eye-to-hand calibration on synthetic views with a known camera mount and board mount."""

from __future__ import annotations

import numpy as np
import pytest

from calibration import METHODS, CalibrationError, HandEyeSettings, solve_hand_eye
from calibration.hand_eye import pose_difference
from tests.calibration.synthetic import INTRINSICS, true_frames, views


def test_noisy_views_with_one_bad_robot_pose_recover_both_mounts_and_reject_the_bad_view():
    result = solve_hand_eye(views(noise_px=0.3, bad=(4,)), INTRINSICS)
    base_T_camera, tool_T_board = true_frames()
    mm, deg = pose_difference(result.base_T_camera, base_T_camera)
    assert mm < 1.0 and deg < 0.2, (mm, deg)
    mm, deg = pose_difference(result.tool_T_board, tool_T_board)
    assert mm < 1.0 and deg < 0.2, (mm, deg)
    rejected = {v.name: v.rejected for v in result.views if v.rejected}
    assert list(rejected) == ["view-4"] and "inconsistent" in rejected["view-4"]
    assert 0.3 < result.rms_px < 0.5  # the noise's own level: 0.3 px per axis, 0.42 px per corner
    # every OpenCV method ran on the same views; most land within 10 mm of the refined result (on
    # these views Andreff's linear solution is tens of mm off: the reason the methods are compared)
    assert {m.method for m in result.methods} == set(METHODS)
    spread = result.method_spread()
    assert sum(mm < 10.0 and deg < 1.0 for mm, deg in spread.values()) >= 3, spread
    best = min(result.methods, key=lambda m: m.rms_px)
    assert result.method.startswith(best.method) and result.rms_px < best.rms_px


def test_the_bad_view_spoils_an_unfiltered_solution():
    """The rejection is what saves the result: with the bad view kept the mount is off."""
    keep_all = HandEyeSettings(outlier_factor=1e9, max_view_rms_px=1e9, max_rms_px=1e9)
    result = solve_hand_eye(views(noise_px=0.3, bad=(4,)), INTRINSICS, keep_all)
    mm, deg = pose_difference(result.base_T_camera, true_frames()[0])
    assert not any(v.rejected for v in result.views)
    assert mm > 2.0 or deg > 0.3, (mm, deg)


def test_too_few_views_and_views_without_rotation_name_the_failed_check():
    with pytest.raises(CalibrationError, match="'min_views' failed: 4 views"):
        solve_hand_eye(views(n=4), INTRINSICS)
    same = [v for v in views() if np.allclose(v.base_T_tool[:3, :3], views()[0].base_T_tool[:3, :3])]
    flat = views()[:1] * 6
    with pytest.raises(CalibrationError, match="pose_diversity"):
        solve_hand_eye(flat, INTRINSICS)
    assert same  # the first view is the upright one
