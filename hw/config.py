"""Configuration of the robot side of the cell: joint limits, smoothing, IK and safety.

The container, the shovel and the camera mount are the cell's (`celebi.cell`), named by the
``cell`` key (default: the packaged default cell); this file adds what only the robot needs.
Every model is a strict `celebi.config_io.ConfigModel` with units in the field names: a bad or
unknown value raises :class:`~celebi.errors.ConfigError` naming the field and the rule, nothing
is clamped silently. ``load_hardware_config()`` reads ``hw/defaults/hardware.toml`` (the shipped
defaults) or a user file.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

from pydantic import BeforeValidator, Field, model_validator

from celebi.cell import Cell, cell_path, load_cell
from celebi.config_io import (
    ConfigModel,
    FiniteFloat,
    NonNegFloat,
    PositiveFloat,
    Vec3,
    read_toml,
    validate_config,
)
from celebi.errors import ConfigError
from hw.ur5e_description import UR5E_POSITION_LIMIT_RAD, UR5E_VELOCITY_LIMIT_RADPS

DEFAULT_HARDWARE_CONFIG = Path(__file__).with_name("defaults") / "hardware.toml"


def _tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


SIX = Field(min_length=6, max_length=6)
Vec6 = Annotated[tuple[FiniteFloat, ...], SIX, BeforeValidator(_tuple)]
PositiveVec6 = Annotated[tuple[PositiveFloat, ...], SIX, BeforeValidator(_tuple)]


class JointLimits(ConfigModel):
    """Per-joint limits of the arm (rad, rad/s, rad/s², rad/s³), shoulder pan first."""

    position_min_rad: Vec6 = tuple(-v for v in UR5E_POSITION_LIMIT_RAD)
    position_max_rad: Vec6 = UR5E_POSITION_LIMIT_RAD
    velocity_radps: PositiveVec6 = UR5E_VELOCITY_LIMIT_RADPS
    # UR does not publish acceleration limits (MoveIt's UR description uses 180°/s², ur-rtde caps
    # commands at 40 rad/s²); 360°/s² lets the short skill stages keep pace with the simulator.
    acceleration_radps2: PositiveVec6 = (2 * math.pi,) * 6
    jerk_radps3: PositiveVec6 = (20 * math.pi,) * 6

    @model_validator(mode="after")
    def _ordered(self) -> JointLimits:
        if any(lo >= hi for lo, hi in zip(self.position_min_rad, self.position_max_rad, strict=True)):
            raise ConfigError(f"position_min_rad must be below position_max_rad, got {self.position_min_rad} "
                             f"and {self.position_max_rad}")
        return self


class CartesianConfig(ConfigModel):
    """Limits of the smoothed tool motion (norms along the path).

    Velocities default to the waypoint path's own (the simulator's fixed velocities), so the real
    motion takes about as long as the simulated one; ``max_*velocity`` cap them.
    """

    max_velocity_mps: PositiveFloat = 0.25
    max_acceleration_mps2: PositiveFloat = 0.5
    max_jerk_mps3: PositiveFloat = 5.0
    max_angular_velocity_radps: PositiveFloat = 1.5
    max_angular_acceleration_radps2: PositiveFloat = 2.0
    max_angular_jerk_radps3: PositiveFloat = 20.0


class IKConfig(ConfigModel):
    """Damped-least-squares IK constants (see :func:`hw.kinematics.solve_ik`)."""

    # 10 nm: far below the 0.1 mm required, so finite differences of a path stay clean
    eps_position_m: PositiveFloat = 1e-8
    eps_rotation_rad: PositiveFloat = 1e-8
    max_iterations: Annotated[int, Field(ge=1)] = 100
    damping: PositiveFloat = 1e-8  # λ² added to J·Jᵀ
    max_step_rad: PositiveFloat = 0.5  # largest joint change per iteration, keeps far seeds on their branch
    min_singular_value: PositiveFloat = 1e-3  # a smaller σ_min of the tool Jacobian counts as singular
    # Along a path: largest joint change between consecutive samples before it counts as a flip.
    max_joint_step_rad: PositiveFloat = 0.05


class SafetyConfig(ConfigModel):
    """Checks every trajectory must pass before the robot moves (see :mod:`hw.safety`)."""

    workspace_min_m: Vec3 = (0.10, -0.35, -0.005)  # TCP box in the base frame
    workspace_max_m: Vec3 = (0.75, 0.35, 0.55)
    joint_margin_rad: NonNegFloat = 0.05  # distance kept from every joint position limit
    max_tcp_speed_mps: PositiveFloat = 0.25
    wall_clearance_m: NonNegFloat = 0.005  # shovel solid to the container walls, below the wall tops
    floor_clearance_m: NonNegFloat = 0.0  # shovel solid to the container floor (0: may touch it)
    # the arm's links (capsules a few mm wider than the links: that is the margin) to the table, the
    # container walls and the camera mount (hw.arm_collision); the default skills' Θ corners bring the
    # third wrist's capsule within 2.3 mm of the back wall, so a margin on top refuses them
    arm_clearance_m: NonNegFloat = 0.0
    camera_mount_size_m: Vec3 = (0.12, 0.12, 0.12)  # a box around the camera pose, modelling its mount
    max_duration_s: PositiveFloat = 60.0
    start_tolerance_rad: PositiveFloat = 0.01  # robot must be this close to the trajectory's first sample

    @model_validator(mode="after")
    def _box(self) -> SafetyConfig:
        if any(a >= b for a, b in zip(self.workspace_min_m, self.workspace_max_m, strict=True)):
            raise ConfigError(f"workspace_min_m must be below workspace_max_m, got {self.workspace_min_m}, "
                             f"{self.workspace_max_m}")
        return self


class HardwareConfig(ConfigModel):
    """The robot side of one cell. ``control_rate_hz`` is the rate trajectories are sampled at (UR: 500 Hz).

    ``cell`` (the container, the shovel solid and TCP, the camera mount): a `celebi.cell.Cell`; in
    TOML a packaged cell name or a cell file path (relative to the hardware file).
    """

    cell: Cell = Field(default_factory=load_cell)
    joint_limits: JointLimits = JointLimits()
    cartesian: CartesianConfig = CartesianConfig()
    ik: IKConfig = IKConfig()
    safety: SafetyConfig = SafetyConfig()
    control_rate_hz: PositiveFloat = 500.0
    # Elbow up, wrist down, tool neutral 0.20 m above the container floor centre (default cell);
    # seeds IK when no current configuration is given.
    home_q_rad: Vec6 = (0.323, -1.38, -2.0199, -1.3125, 1.5708, -1.2478)
    approach_height_m: PositiveFloat = 0.05  # approaches travel this far above the wall tops

    @model_validator(mode="before")
    @classmethod
    def _named_cell(cls, data: Any) -> Any:
        if isinstance(data, dict) and isinstance(data.get("cell"), str):
            return {**data, "cell": load_cell(data["cell"])}
        return data

    @property
    def dt_s(self) -> float:
        return 1.0 / self.control_rate_hz


def load_hardware_config(path: str | Path | None = None, cell: str | Path | None = None) -> HardwareConfig:
    """Read the hardware settings from TOML (default: the shipped ``hw/defaults/hardware.toml``);
    ``cell`` (a packaged name or a cell file) replaces the file's own ``cell``."""
    path = Path(path) if path is not None else DEFAULT_HARDWARE_CONFIG
    data = read_toml(path, "hardware config")
    if cell is not None:
        data["cell"] = str(cell)
    elif isinstance(data.get("cell"), str) and data["cell"].endswith(".toml"):
        data["cell"] = str(cell_path(data["cell"], path.parent))
    return validate_config(HardwareConfig, data, f"hardware config ({path})")
