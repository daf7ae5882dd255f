"""The ChArUco calibration board as OpenCV sees it: one definition for the printer, the simulated
camera (which renders OpenCV's own board image) and the hand-eye solver (which detects it).

The board is described by the cell (`celebi.cell.CalibrationBoard`); this module only turns that
description into OpenCV objects, so every user of the board agrees on its squares, markers and
frame. Board frame (OpenCV's): origin at the pattern's first chessboard corner (the top-left of
`board_image`), x to the right along ``squares_x``, y down along ``squares_y``, z into the plate.
"""

from __future__ import annotations

import cv2
import numpy as np

from celebi.cell import CalibrationBoard
from celebi.errors import ConfigError


def charuco_board(board: CalibrationBoard) -> cv2.aruco.CharucoBoard:
    """OpenCV's board of this description (metres)."""
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
    n_markers = (board.squares_x * board.squares_y) // 2
    if n_markers > dictionary.bytesList.shape[0]:
        raise ConfigError(f"board: {board.squares_x}×{board.squares_y} squares need {n_markers} markers, "
                          f"{board.dictionary} has {dictionary.bytesList.shape[0]}")
    return cv2.aruco.CharucoBoard((board.squares_x, board.squares_y), board.square_m, board.marker_m,
                                  dictionary)


def board_image(board: CalibrationBoard, px_per_m: float) -> np.ndarray:
    """The plate's image (uint8, rows along board y): OpenCV's pattern with the white ``margin_m``
    border; pixel (row, col) covers board coordinates x = (col − margin_px) / px_per_m, y likewise."""
    if not (np.isfinite(px_per_m) and 100.0 <= px_per_m <= 1e6):
        raise ConfigError(f"board image px_per_m must be in [100, 1e6], got {px_per_m}")
    w, h = board.size_m
    margin = int(round(board.margin_m * px_per_m))
    size = (int(round(w * px_per_m)) + 2 * margin, int(round(h * px_per_m)) + 2 * margin)
    return charuco_board(board).generateImage(size, marginSize=margin, borderBits=1)


def print_scale_note(board: CalibrationBoard, dpi: float) -> str:
    """What to check on a printed board (a printer that scales to fit changes the squares)."""
    return (f"print at 100 % (no 'fit to page') at {dpi:g} dpi; then measure a square: it must be "
            f"{board.square_m * 1000:.1f} mm, and a marker {board.marker_m * 1000:.1f} mm")
