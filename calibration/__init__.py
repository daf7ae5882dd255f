"""Calibration of a cell: where the camera, the container and the shovel's tip really are.

- `hand_eye`: the camera mount (eye-to-hand, a ChArUco board on the tool; OpenCV's five methods
  compared, a joint refinement, inconsistent views dropped);
- `container`: the container frame and so the height-map grid, from a point cloud (Open3D RANSAC);
- `tcp`: the shovel's TCP by the pivot method, checked against the CAD transform;
- `cell_file`: the one file they write, in the cell's own TOML format.
"""

from calibration.board import BoardDetection, BoardPose, board_pose, detect_board
from calibration.cell_file import write_calibration
from calibration.container import ContainerResult, ContainerSettings, fit_container
from calibration.errors import CalibrationError
from calibration.hand_eye import METHODS, HandEyeResult, HandEyeSettings, HandEyeView, solve_hand_eye
from calibration.tcp import PivotResult, PivotSettings, solve_pivot

__all__ = [
    "METHODS",
    "BoardDetection",
    "BoardPose",
    "CalibrationError",
    "ContainerResult",
    "ContainerSettings",
    "HandEyeResult",
    "HandEyeSettings",
    "HandEyeView",
    "PivotResult",
    "PivotSettings",
    "board_pose",
    "detect_board",
    "fit_container",
    "solve_hand_eye",
    "solve_pivot",
    "write_calibration",
]
