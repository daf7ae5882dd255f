"""The board in an image: ChArUco corners (OpenCV's detector) and the board's pose by solvePnP.

A view is usable when enough chessboard corners are found (`MIN_CORNERS`: a pose from fewer is
poorly conditioned); its pose is IPPE's planar solution refined by Levenberg–Marquardt, and its
reprojection residual (RMS over the corners, px) says how well that pose explains the detections.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from celebi.cell import CalibrationBoard
from hw.charuco import charuco_board
from hw.protocols import CameraIntrinsics

MIN_CORNERS = 6


@dataclass(frozen=True)
class BoardDetection:
    """Chessboard corners found in one image: pixel positions (N, 2), their ids (N,) and their
    positions on the board (N, 3, board frame, m); ``markers``: ArUco markers found."""

    corners_px: np.ndarray
    ids: np.ndarray
    object_m: np.ndarray
    markers: int

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class BoardPose:
    """``camera_T_board`` (4×4) of one view and its reprojection residual (RMS and max, px)."""

    camera_T_board: np.ndarray
    rms_px: float
    max_px: float


def detect_board(image: np.ndarray, board: CalibrationBoard) -> BoardDetection:
    """The board's corners in a grey ``image`` (uint8); an empty detection where it is not seen."""
    cv_board = charuco_board(board)
    corners, ids, _, marker_ids = cv2.aruco.CharucoDetector(cv_board).detectBoard(np.asarray(image))
    n_markers = 0 if marker_ids is None else len(marker_ids)
    if ids is None or len(ids) == 0:
        return BoardDetection(np.zeros((0, 2)), np.zeros(0, dtype=int), np.zeros((0, 3)), n_markers)
    ids = ids.reshape(-1).astype(int)
    obj = np.asarray(cv_board.getChessboardCorners(), dtype=float)[ids]
    return BoardDetection(corners.reshape(-1, 2).astype(float), ids, obj, n_markers)


def project(camera_T_board: np.ndarray, object_m: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Board points (N, 3) projected into the image (N, 2) through the intrinsics and distortion."""
    T = np.asarray(camera_T_board, dtype=float)
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    px, _ = cv2.projectPoints(np.asarray(object_m, dtype=float), rvec, T[:3, 3], intrinsics.matrix(),
                              np.asarray(intrinsics.distortion, dtype=float))
    return px.reshape(-1, 2)


def residuals_px(camera_T_board: np.ndarray, det: BoardDetection, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Per corner: the distance (px) between where it was found and where the pose puts it."""
    return np.linalg.norm(project(camera_T_board, det.object_m, intrinsics) - det.corners_px, axis=1)


def board_pose(det: BoardDetection, intrinsics: CameraIntrinsics) -> BoardPose | None:
    """The board's pose in the camera from one detection; None with fewer than `MIN_CORNERS` corners."""
    if len(det) < MIN_CORNERS:
        return None
    K, dist = intrinsics.matrix(), np.asarray(intrinsics.distortion, dtype=float)
    obj, img = det.object_m.astype(np.float64), det.corners_px.astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.reshape(3)
    r = residuals_px(T, det, intrinsics)
    return BoardPose(T, float(np.sqrt(np.mean(r**2))), float(r.max()))
