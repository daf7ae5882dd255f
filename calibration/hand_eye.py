"""Eye-to-hand calibration: a fixed camera, a ChArUco board carried by the tool.

Each view pairs the tool's pose in the robot base (``base_T_tool``, from the robot's measured
joints) with the board's pose in the camera (solvePnP of its detected corners). The unknowns are
the camera mount ``base_T_camera`` and the board on the tool ``tool_T_board``, linked per view by
``base_T_tool_i · tool_T_board = base_T_camera · camera_T_board_i``.

`cv2.calibrateHandEye` solves the eye-in-hand form ``base_T_gripper · gripper_T_cam · cam_T_target
= const``; fed the *inverted* robot poses (``tool_T_base``) it returns ``base_T_camera`` for a camera
that does not move (the eye-to-hand trick of OpenCV's documentation). Every method (Tsai, Park,
Horaud, Andreff, Daniilidis) runs on the same views and is scored the same way — the reprojection
of every board corner through the chain it implies — and the best one starts a joint refinement
of both transforms on all corners (Levenberg–Marquardt). A view that disagrees with the others (its
residual far above theirs: a robot pose read before the arm settled, a misdetection) is dropped and
the rest solved again, one view at a time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from calibration.board import BoardDetection, BoardPose, project
from calibration.errors import CalibrationError
from celebi.errors import ConfigError
from hw.protocols import CameraIntrinsics

logger = logging.getLogger(__name__)

METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


@dataclass(frozen=True)
class HandEyeView:
    """One robot pose and what the camera saw there; ``pose`` None: the board was not found."""

    name: str
    base_T_tool: np.ndarray
    detection: BoardDetection
    pose: BoardPose | None


@dataclass(frozen=True)
class HandEyeSettings:
    """Acceptance of views and results (px: reprojection through the calibrated chain)."""

    max_view_pnp_rms_px: float = 1.0  # a view whose own board pose explains its corners worse is dropped
    max_view_rms_px: float = 1.5  # a view whose corners the solved chain misses by more is inconsistent
    outlier_factor: float = 4.0  # ... or by more than this × the median of the views
    max_rms_px: float = 1.0  # the accepted views together
    min_views: int = 6
    min_rotation_deg: float = 15.0  # the largest rotation between two views (hand-eye needs rotation)

    def __post_init__(self) -> None:
        if self.min_views < 3:
            raise ConfigError(f"min_views must be at least 3 (hand-eye needs two motions), got "
                             f"{self.min_views}")


@dataclass(frozen=True)
class MethodResult:
    """One OpenCV method on the accepted views: its transforms and the reprojection they give."""

    method: str
    base_T_camera: np.ndarray
    tool_T_board: np.ndarray
    rms_px: float


@dataclass(frozen=True)
class ViewResidual:
    """A view's verdict: reprojection RMS (px) of its corners through the solved chain (nan where
    the board was not found), its own solvePnP RMS, how far (mm) the chain puts the board from where
    the view's PnP sees it, and why it was dropped ("" if it was used)."""

    name: str
    corners: int
    rms_px: float
    pnp_rms_px: float
    board_offset_mm: float
    rejected: str = ""


@dataclass(frozen=True)
class HandEyeResult:
    base_T_camera: np.ndarray
    tool_T_board: np.ndarray
    method: str
    rms_px: float
    views: list[ViewResidual]
    methods: list[MethodResult] = field(default_factory=list)

    @property
    def used(self) -> list[ViewResidual]:
        return [v for v in self.views if not v.rejected]

    def method_spread(self) -> dict[str, tuple[float, float]]:
        """Per method: how far its camera mount lies from the result (mm, deg)."""
        return {r.method: pose_difference(r.base_T_camera, self.base_T_camera) for r in self.methods}


def pose_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(translation mm, rotation deg) between two 4×4 poses."""
    d = np.linalg.inv(a) @ b
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3]) * 1e3), float(np.degrees(Rotation.from_matrix(d[:3, :3])
                                                                               .magnitude()))


def _matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(t).reshape(3)
    return T


def _board_on_tool(views: list[HandEyeView], base_T_camera: np.ndarray) -> np.ndarray:
    """``tool_T_board`` averaged over the views (rotations by their chordal mean)."""
    each = [np.linalg.inv(v.base_T_tool) @ base_T_camera @ v.pose.camera_T_board for v in views]
    R = Rotation.from_matrix(np.stack([T[:3, :3] for T in each])).mean().as_matrix()
    return _matrix(R, np.mean([T[:3, 3] for T in each], axis=0))


def predicted_camera_T_board(view: HandEyeView, base_T_camera: np.ndarray, tool_T_board: np.ndarray):
    return np.linalg.inv(base_T_camera) @ view.base_T_tool @ tool_T_board


def view_rms_px(view: HandEyeView, base_T_camera, tool_T_board, intrinsics: CameraIntrinsics) -> float:
    det = view.detection
    px = project(predicted_camera_T_board(view, base_T_camera, tool_T_board), det.object_m, intrinsics)
    return float(np.sqrt(np.mean(np.sum((px - det.corners_px) ** 2, axis=1))))


def _pooled_rms(views, base_T_camera, tool_T_board, intrinsics) -> float:
    sq = [view_rms_px(v, base_T_camera, tool_T_board, intrinsics) ** 2 * len(v.detection) for v in views]
    return float(np.sqrt(np.sum(sq) / sum(len(v.detection) for v in views)))


def solve_method(views: list[HandEyeView], method: str, intrinsics: CameraIntrinsics) -> MethodResult:
    """One of `METHODS` on ``views`` (each with a board pose)."""
    tool_T_base = [np.linalg.inv(v.base_T_tool) for v in views]
    cam_T_board = [v.pose.camera_T_board for v in views]
    R, t = cv2.calibrateHandEye(
        [T[:3, :3] for T in tool_T_base], [T[:3, 3].reshape(3, 1) for T in tool_T_base],
        [T[:3, :3] for T in cam_T_board], [T[:3, 3].reshape(3, 1) for T in cam_T_board],
        method=METHODS[method],
    )
    base_T_camera = _matrix(R, t)
    tool_T_board = _board_on_tool(views, base_T_camera)
    return MethodResult(method, base_T_camera, tool_T_board, _pooled_rms(views, base_T_camera, tool_T_board,
                                                                         intrinsics))


def refine(views: list[HandEyeView], base_T_camera: np.ndarray, tool_T_board: np.ndarray,
           intrinsics: CameraIntrinsics, robust_px: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Both transforms refined together on every corner of every view (reprojection; least squares,
    or with ``robust_px`` a Huber loss of that scale, so a bad view cannot drag the others along)."""

    def unpack(x):
        return (_matrix(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6]),
                _matrix(Rotation.from_rotvec(x[6:9]).as_matrix(), x[9:12]))

    def residuals(x):
        bTc, tTb = unpack(x)
        out = [project(predicted_camera_T_board(v, bTc, tTb), v.detection.object_m, intrinsics)
               - v.detection.corners_px for v in views]
        return np.concatenate(out).ravel()

    x0 = np.concatenate([Rotation.from_matrix(base_T_camera[:3, :3]).as_rotvec(), base_T_camera[:3, 3],
                         Rotation.from_matrix(tool_T_board[:3, :3]).as_rotvec(), tool_T_board[:3, 3]])
    if robust_px is None:
        sol = least_squares(residuals, x0, method="lm", x_scale="jac")
    else:
        sol = least_squares(residuals, x0, method="trf", loss="huber", f_scale=robust_px, x_scale="jac")
    return unpack(sol.x)


def _rotation_span_deg(views: list[HandEyeView]) -> float:
    R = Rotation.from_matrix(np.stack([v.base_T_tool[:3, :3] for v in views]))
    return float(max(np.degrees((R[i].inv() * R).magnitude()).max() for i in range(len(views))))


def _solve(views, intrinsics) -> tuple[list[MethodResult], np.ndarray, np.ndarray, str]:
    results = []
    for name in METHODS:
        try:
            results.append(solve_method(views, name, intrinsics))
        except cv2.error as e:  # a degenerate set for this method: the others still compete
            logger.warning("hand-eye method %s failed: %s", name, e)
    if not results:
        raise CalibrationError("hand_eye_methods", "no OpenCV hand-eye method found a solution")
    best = min(results, key=lambda r: r.rms_px)
    return results, best.base_T_camera, best.tool_T_board, f"{best.method} + joint reprojection refinement"


def solve_hand_eye(views: list[HandEyeView], intrinsics: CameraIntrinsics,
                   settings: HandEyeSettings = HandEyeSettings()) -> HandEyeResult:
    """The camera mount and the board on the tool from ``views``; `CalibrationError` naming the check
    that failed when too few views are good, they rotate too little, or the result fits them badly."""
    s = settings
    rejected: dict[str, str] = {}
    for v in views:
        if v.pose is None:
            rejected[v.name] = f"board not found ({len(v.detection)} corners, {v.detection.markers} markers)"
        elif v.pose.rms_px > s.max_view_pnp_rms_px:
            rejected[v.name] = f"its own board pose misses its corners by {v.pose.rms_px:.2f} px RMS"
    good = [v for v in views if v.name not in rejected]
    if len(good) < s.min_views:
        raise CalibrationError("min_views", f"{len(good)} views show the board well, at least {s.min_views} "
                                            f"needed; dropped: {rejected}")
    span = _rotation_span_deg(good)
    if span < s.min_rotation_deg:
        raise CalibrationError("pose_diversity", f"the tool rotates at most {span:.1f}° between views, at "
                                                 f"least {s.min_rotation_deg:g}° needed")
    while True:
        methods, _, _, method = _solve(good, intrinsics)
        best = min(methods, key=lambda r: r.rms_px)
        # the robust fit decides who is inconsistent; the plain one (on the views kept) is the result
        bTc, tTb = refine(good, best.base_T_camera, best.tool_T_board, intrinsics, robust_px=1.0)
        rms = {v.name: view_rms_px(v, bTc, tTb, intrinsics) for v in good}
        worst = max(good, key=lambda v: rms[v.name])
        limit = max(s.max_view_rms_px, s.outlier_factor * float(np.median(list(rms.values()))))
        if rms[worst.name] <= limit or len(good) <= s.min_views:
            break
        rejected[worst.name] = (f"inconsistent with the other views: {rms[worst.name]:.2f} px RMS "
                                f"(> {limit:.2f})")
        logger.info("hand-eye: dropping view %s (%s)", worst.name, rejected[worst.name])
        good = [v for v in good if v is not worst]
    bTc, tTb = refine(good, bTc, tTb, intrinsics)
    rms = {v.name: view_rms_px(v, bTc, tTb, intrinsics) for v in good}
    residuals = []
    for v in views:
        if v.pose is None:
            residuals.append(ViewResidual(v.name, len(v.detection), float("nan"), float("nan"), float("nan"),
                                          rejected[v.name]))
            continue
        pred = predicted_camera_T_board(v, bTc, tTb)
        offset = float(np.linalg.norm(pred[:3, 3] - v.pose.camera_T_board[:3, 3]) * 1e3)
        residuals.append(ViewResidual(v.name, len(v.detection), view_rms_px(v, bTc, tTb, intrinsics),
                                      v.pose.rms_px, offset, rejected.get(v.name, "")))
    result = HandEyeResult(bTc, tTb, method, _pooled_rms(good, bTc, tTb, intrinsics), residuals, methods)
    if result.rms_px > s.max_rms_px:
        raise CalibrationError("reprojection_rms_px", f"the accepted views' corners are reprojected "
                                                      f"{result.rms_px:.2f} px RMS, at most {s.max_rms_px:g}")
    if max(rms[v.name] for v in good) > limit:
        raise CalibrationError("view_consistency", f"after dropping {len(views) - len(good)} views the "
                                                   f"worst view still misses by {rms[worst.name]:.2f} px")
    return result
