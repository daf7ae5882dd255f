"""The robot cell: the soil container, the shovel and the camera mount, described once.

The packaged description is ``celebi/cells/default.toml``; every layer derives from it instead
of keeping its own copy: the simulator scene (container size, wall friction, the shovel solid),
the skills' start poses (`ContainerConfig.landmark`), the height-map grid, and the robot's safety
guard, which checks the very boxes the simulator collides with (`ShovelConfig.boxes`).

A cell is named by a packaged name (``"default"``, ``"paper"``) or a TOML path; a file of your
own lists only what differs from the default cell and is laid over it (`load_cell`).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from celebi.config_io import (
    ConfigModel,
    FiniteFloat,
    NonNegFloat,
    PositiveFloat,
    PositiveVec3,
    Vec3,
    deep_merge,
    read_toml,
    validate_config,
)
from celebi.errors import ConfigError
from celebi.geometry import Box, Pose

CELLS_DIR = Path(__file__).resolve().parent / "cells"
DEFAULT_CELL = "default"

#: the shovel fields a simulator scene takes from the cell (`celebi.sim.config.ToolConfig`)
SHOVEL_GEOMETRY = ("blade_width", "blade_length", "thickness", "wall_height")

#: points of the container a skill's start is placed relative to (see `ContainerConfig.landmark`)
Landmark = Literal["back_wall", "front_wall"]


class ContainerConfig(ConfigModel):
    """The soil container: inner ``size`` (m: length x, width y, wall height z), the soil–wall
    Coulomb ``friction``, the soil–floor ``floor_friction`` (None: the walls' value; a floor may
    be rougher than the walls, e.g. a rubber mat), and ``base_T_container``, the container frame
    (origin at the inner floor corner, x along the length = the push direction, z up) in the
    robot's base frame."""

    size: PositiveVec3
    friction: NonNegFloat
    floor_friction: NonNegFloat | None = None
    base_T_container: Pose

    def landmark(self, name: Landmark) -> np.ndarray:
        """A point of the container frame (m) on the floor's centre line: the foot of the back wall
        (x = 0) or of the front wall (x = length)."""
        x = {"back_wall": 0.0, "front_wall": self.size[0]}[name]
        return np.array([x, self.size[1] / 2, 0.0])


class ShovelConfig(ConfigModel):
    """The shovel solid (m) in the tool frame, and its TCP ``flange_T_tool``.

    Tool frame: origin at the centre of the blade's tip edge, x = normal of the blade's front
    (scooping) face, y along the blade's width, z from the tip toward the handle. The blade is a
    plate ``blade_width`` (y) × ``blade_length`` (z) × ``thickness`` (x) behind the front face;
    two side plates along its long edges and a back plate at its far end, each ``thickness``
    thick, stand ``wall_height`` in front of it (0: a flat blade).
    """

    blade_width: PositiveFloat
    blade_length: PositiveFloat
    thickness: PositiveFloat
    wall_height: NonNegFloat
    flange_T_tool: Pose
    # what the arm carries on its flange (the shovel, its mount, a calibration board): the controller's
    # payload, which its collision detection and dynamics depend on; centre of mass in the tool frame
    mass_kg: Annotated[float, Field(ge=0.0, le=5.0, allow_inf_nan=False)] = 0.0
    mass_centre_m: Vec3 = (0.0, 0.0, 0.0)

    def payload(self) -> tuple[float, tuple[float, float, float]]:
        """(mass kg, centre of mass in the flange frame m): what a UR controller's setPayload takes."""
        com = self.flange_T_tool.apply(np.asarray(self.mass_centre_m))
        return self.mass_kg, (float(com[0]), float(com[1]), float(com[2]))

    @model_validator(mode="after")
    def _plates_fit(self) -> ShovelConfig:
        shovel_boxes(self.blade_width, self.blade_length, self.thickness, self.wall_height)
        return self

    def boxes(self) -> tuple[Box, ...]:
        return shovel_boxes(self.blade_width, self.blade_length, self.thickness, self.wall_height)


class CameraMount(ConfigModel):
    """Where the depth camera looks from: ``base_T_camera``, nominal until hand-eye calibration
    measures it (camera frame: z along the optical axis)."""

    base_T_camera: Pose


#: the ArUco dictionaries a calibration board may use (OpenCV's names, `cv2.aruco.DICT_*`)
ArucoDictionary = Literal["DICT_4X4_50", "DICT_4X4_100", "DICT_5X5_50", "DICT_5X5_100", "DICT_6X6_50",
                          "DICT_6X6_250"]


class CalibrationBoard(ConfigModel):
    """The ChArUco board hand-eye calibration watches: ``squares_x`` × ``squares_y`` chessboard squares
    of ``square_m`` with ArUco markers of ``marker_m`` from ``dictionary``, on a plate with a white
    border of ``margin_m``, mounted on the tool at ``tool_T_board`` (board frame: OpenCV's, origin at
    the pattern's first corner, x along its squares_x side, z into the plate — the printed face looks
    along −z). The mount is a CAD guess: hand-eye calibration measures it along with the camera."""

    squares_x: Annotated[int, Field(ge=3, le=40)]
    squares_y: Annotated[int, Field(ge=3, le=40)]
    square_m: PositiveFloat
    marker_m: PositiveFloat
    dictionary: ArucoDictionary
    margin_m: NonNegFloat
    tool_T_board: Pose

    @model_validator(mode="after")
    def _marker_fits(self) -> CalibrationBoard:
        if not self.marker_m < self.square_m:
            raise ConfigError(f"board.marker_m ({self.marker_m} m) must be below board.square_m "
                              f"({self.square_m} m)")
        return self

    @property
    def size_m(self) -> tuple[float, float]:
        """The pattern's extent (m) along board x and y (the plate adds ``margin_m`` on every side)."""
        return self.squares_x * self.square_m, self.squares_y * self.square_m


class CalibrationRecord(ConfigModel):
    """How a frame of this cell was measured: when (ISO ``date``), by which ``method``, with which
    ``residuals`` (named with their units, e.g. ``reprojection_rms_px``), from how many ``views``."""

    date: str
    method: str
    residuals: dict[str, FiniteFloat] = Field(default_factory=dict)
    views: Annotated[int, Field(ge=0)] = 0


class IdentifiedSoil(ConfigModel):
    """The soil of this cell as `celebi-agent calibrate soil` identified it from executions (each value
    unset: not identified, the scene's own holds). The loop's model takes them over its scene's
    (`scene_overrides`); a scene's explicit overrides still win over them."""

    friction_angle_deg: Annotated[float, Field(gt=0.0, lt=90.0)] | None = None
    youngs_modulus: Annotated[float, Field(gt=0.0)] | None = None
    density: Annotated[float, Field(gt=0.0)] | None = None
    tool_friction: NonNegFloat | None = None
    wall_friction: NonNegFloat | None = None
    floor_friction: NonNegFloat | None = None

    def scene_overrides(self) -> dict[str, dict]:
        """The identified values as `celebi.sim.with_overrides` sections."""
        out: dict[str, dict] = {}
        for key in ("friction_angle_deg", "youngs_modulus", "density"):
            if getattr(self, key) is not None:
                out.setdefault("material", {})[key] = getattr(self, key)
        if self.tool_friction is not None:
            out["tool"] = {"friction": self.tool_friction}
        for key, field in (("wall_friction", "friction"), ("floor_friction", "floor_friction")):
            if getattr(self, key) is not None:
                out.setdefault("container", {})[field] = getattr(self, key)
        return out


CalibrationName = Literal["hand_eye", "container", "tcp", "soil"]

#: the calibrations a cell records, and the frame each one measures
CALIBRATED_FRAMES = {
    "hand_eye": "camera.base_T_camera",
    "container": "container.base_T_container",
    "tcp": "shovel.flange_T_tool",
}


class Cell(ConfigModel):
    """The container, the shovel and the camera mount of one lab set-up, the board that calibrates
    them, and ``calibration``: how each measured frame was measured (keys of `CALIBRATED_FRAMES`;
    a frame without a record is nominal)."""

    container: ContainerConfig
    shovel: ShovelConfig
    camera: CameraMount
    board: CalibrationBoard
    soil: IdentifiedSoil = IdentifiedSoil()
    calibration: dict[CalibrationName, CalibrationRecord] = Field(default_factory=dict)

    def digest(self) -> str:
        """16 hex digits of this cell's every value: two processes with the same digest run the same
        frames, solids and calibration (the agents announce it, `celebi-agent status` compares)."""
        import hashlib
        import json

        text = json.dumps(self.model_dump(mode="json"), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def camera_pose_source(self) -> str:
        """Where ``camera.base_T_camera`` comes from, for `hw.protocols.CameraPose.source`."""
        r = self.calibration.get("hand_eye")
        if r is None:
            return "configured (the cell's nominal camera mount)"
        return f"hand-eye calibration {r.date} ({r.method})"

    def container_T_camera(self, parent_T_camera: Pose | None = None, parent_frame: str = "base") -> Pose:
        """The camera's pose in the container frame: the one transform every reader of camera data
        uses (the camera agent, the point-cloud height map, calibration). ``parent_T_camera``: a
        measured pose in the robot base (``parent_frame="base"``, hand-eye calibration) or in the
        container frame; None: the nominal mount of this cell."""
        if parent_T_camera is None:
            parent_T_camera, parent_frame = self.camera.base_T_camera, "base"
        if parent_frame == "container":
            return parent_T_camera
        if parent_frame == "base":
            return self.container.base_T_container.inverse() @ parent_T_camera
        raise ConfigError(f"a camera pose's parent frame must be 'base' or 'container', got {parent_frame!r}")


def shovel_boxes(
    blade_width: float, blade_length: float, thickness: float, wall_height: float
) -> tuple[Box, ...]:
    """The shovel as boxes in the tool frame that touch but do not overlap: the blade, the side
    plates (tool −y, +y) and the back plate (between the side plates); no plates if ``wall_height`` is 0.

    The simulator's contact field and the robot's clearance check are both built from these.
    """
    W, L, t, h = blade_width, blade_length, thickness, wall_height
    if not (t < W / 2 and t < L):
        raise ConfigError(
            f"shovel thickness {t} m must be below half the blade_width ({W} m) and the blade_length ({L} m)"
        )
    boxes = [Box("blade", (-t / 2, 0.0, L / 2), (t / 2, W / 2, L / 2))]
    if h > 0:
        for side, name in ((-1.0, "side_plate_neg_y"), (1.0, "side_plate_pos_y")):
            boxes.append(Box(name, (h / 2, side * (W / 2 - t / 2), L / 2), (h / 2, t / 2, L / 2)))
        boxes.append(Box("back_plate", (h / 2, 0.0, L - t / 2), (h / 2, W / 2 - t, t / 2)))
    return tuple(boxes)


def cell_names() -> list[str]:
    """The packaged cells."""
    return sorted(p.stem for p in CELLS_DIR.glob("*.toml"))


def cell_path(ref: str | Path, base_dir: str | Path | None = None) -> Path:
    """The file a cell reference names: a packaged name, or a ``.toml`` path (relative to
    ``base_dir`` if given, e.g. the folder of the scene that names it)."""
    ref = Path(ref)
    if ref.suffix != ".toml":
        path = CELLS_DIR / f"{ref}.toml"
        if not path.is_file():
            raise ConfigError(
                f"unknown cell {str(ref)!r}; packaged cells: {cell_names()} (or give a .toml path)"
            )
        return path
    return ref if ref.is_absolute() or base_dir is None else Path(base_dir) / ref


@lru_cache(maxsize=16)
def _load(path: Path, mtime_ns: int) -> Cell:
    data = read_toml(path, "cell")
    if path != CELLS_DIR / f"{DEFAULT_CELL}.toml":
        data = deep_merge(read_toml(CELLS_DIR / f"{DEFAULT_CELL}.toml", "cell"), data)
    return validate_config(Cell, data, f"cell ({path})")


def load_cell(ref: str | Path = DEFAULT_CELL, base_dir: str | Path | None = None) -> Cell:
    """The cell ``ref`` names (see `cell_path`), laid over the packaged default cell."""
    path = cell_path(ref, base_dir).resolve()
    if not path.is_file():
        raise ConfigError(f"cell file not found: {path}")
    return _load(path, path.stat().st_mtime_ns)
