"""Synthetic calibration data with known answers: a camera mount, a board on the tool, views of it."""

from __future__ import annotations

import numpy as np

from calibration.board import BoardDetection, board_pose
from calibration.hand_eye import HandEyeView
from calibration.plan import hand_eye_poses
from celebi.cell import load_cell
from celebi.geometry import Pose
from hw.charuco import charuco_board
from hw.protocols import CameraIntrinsics

INTRINSICS = CameraIntrinsics(920.0, 920.0, 640.0, 360.0, 1280, 720)
CAMERA_ERROR = Pose((0.008, -0.006, 0.003), (0.02, -0.025, 0.01))  # ~1 cm, ~1.9°


def true_frames(cell=None):
    cell = cell or load_cell()
    base_T_camera = (cell.camera.base_T_camera @ CAMERA_ERROR).matrix()
    tool_T_board = (cell.board.tool_T_board @ Pose((0.002, -0.001, 0.0015), (0.01, 0.0, -0.02))).matrix()
    return base_T_camera, tool_T_board


def views(noise_px: float = 0.2, bad: tuple[int, ...] = (), seed: int = 0, n: int = 12):
    """Views of the board from the hand-eye plan, its corners projected with noise; the robot pose of
    each view in ``bad`` is off by 1 cm and 3° (read before the arm settled)."""
    import cv2

    cell = load_cell()
    rng = np.random.default_rng(seed)
    base_T_camera, tool_T_board = true_frames(cell)
    base_T_container = cell.container.base_T_container.matrix()
    obj = np.asarray(charuco_board(cell.board).getChessboardCorners(), dtype=float)
    out = []
    for i, pose in enumerate(hand_eye_poses(cell, n)):
        base_T_tool = base_T_container @ pose.matrix()
        cTb = np.linalg.inv(base_T_camera) @ base_T_tool @ tool_T_board
        rvec, _ = cv2.Rodrigues(cTb[:3, :3])
        px, _ = cv2.projectPoints(obj, rvec, cTb[:3, 3], INTRINSICS.matrix(), np.zeros(5))
        px = px.reshape(-1, 2) + rng.normal(0.0, noise_px, (len(obj), 2))
        det = BoardDetection(px, np.arange(len(obj)), obj, 10)
        measured = base_T_tool
        if i in bad:
            measured = base_T_tool @ Pose((0.01, 0.0, 0.0), (0.0, 0.05, 0.0)).matrix()
        out.append(HandEyeView(f"view-{i}", measured, det, board_pose(det, INTRINSICS)))
    return out
