"""The simulated cell's true frames (`sim_mocks.config.TruthConfig`): what the world really is, as
opposed to what the cell file the agents read says it is."""

from __future__ import annotations

from dataclasses import dataclass

from celebi.cell import Cell, load_cell
from celebi.geometry import Pose
from sim_mocks.config import TruthConfig


@dataclass(frozen=True)
class TrueFrames:
    base_T_camera: Pose
    base_T_container: Pose
    tool_T_board: Pose


def true_frames(truth: TruthConfig, cell: Cell) -> TrueFrames:
    """The truth: ``truth.cell``'s frames (default: ``cell``'s) with the configured errors."""
    nominal = cell if truth.cell is None else load_cell(truth.cell)
    return TrueFrames(
        base_T_camera=nominal.camera.base_T_camera @ truth.camera_error,
        base_T_container=nominal.container.base_T_container @ truth.container_error,
        tool_T_board=nominal.board.tool_T_board @ truth.board_error,
    )
