"""Configuration of the robot cell: frames, limits and safety, as dataclasses loadable from TOML.

Everything the hardware layer needs that a user may want to change lives here, with units in
the field names. Each dataclass validates itself in ``__post_init__`` and raises
:class:`~celebi.errors.ConfigError` naming the field and the allowed range; nothing is clamped
silently. ``load_cell_config()`` reads ``hw/defaults/cell.toml`` (the shipped defaults) or a user
file; unknown keys are rejected so a typo cannot fall back to a default unnoticed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from celebi.config_io import read_toml
from celebi.errors import ConfigError
from hw.ur5e_description import UR5E_POSITION_LIMIT_RAD, UR5E_VELOCITY_LIMIT_RADPS

DEFAULT_CELL_CONFIG = Path(__file__).with_name("defaults") / "cell.toml"


def _vector(name: str, values: Any, n: int) -> tuple[float, ...]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be {n} finite numbers, got {values!r}")
    return tuple(float(v) for v in arr)


def _positive(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{type(obj).__name__}.{name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class Transform:
    """Rigid transform ``parent ← child``: translation (m) and rotation vector (rad), as UR poses."""

    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotvec_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "xyz_m", _vector("Transform.xyz_m", self.xyz_m, 3))
        object.__setattr__(self, "rotvec_rad", _vector("Transform.rotvec_rad", self.rotvec_rad, 3))

    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(self.rotvec_rad).as_matrix()
        T[:3, 3] = self.xyz_m
        return T

    def se3(self) -> pin.SE3:
        T = self.matrix()
        return pin.SE3(T[:3, :3], T[:3, 3])

    @classmethod
    def from_matrix(cls, T: np.ndarray) -> Transform:
        T = np.asarray(T, dtype=float)
        return cls(tuple(T[:3, 3]), tuple(Rotation.from_matrix(T[:3, :3]).as_rotvec()))


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits of the arm (rad, rad/s, rad/s², rad/s³), shoulder pan first."""

    position_min_rad: tuple[float, ...] = tuple(-v for v in UR5E_POSITION_LIMIT_RAD)
    position_max_rad: tuple[float, ...] = UR5E_POSITION_LIMIT_RAD
    velocity_radps: tuple[float, ...] = UR5E_VELOCITY_LIMIT_RADPS
    # UR does not publish acceleration limits (MoveIt's UR description uses 180°/s², ur-rtde caps
    # commands at 40 rad/s²); 360°/s² lets the short skill stages keep pace with the simulator.
    acceleration_radps2: tuple[float, ...] = (2 * math.pi,) * 6
    jerk_radps3: tuple[float, ...] = (20 * math.pi,) * 6

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _vector(f"JointLimits.{f.name}", getattr(self, f.name), 6))
        _positive(self, "velocity_radps", "acceleration_radps2", "jerk_radps3")
        if any(lo >= hi for lo, hi in zip(self.position_min_rad, self.position_max_rad, strict=True)):
            raise ConfigError(
                f"JointLimits.position_min_rad must be below position_max_rad, got {self.position_min_rad} "
                f"and {self.position_max_rad}"
            )


@dataclass(frozen=True)
class ToolConfig:
    """The shovel: TCP ``flange ← tool`` and the blade's size for clearance checks.

    Tool frame (as in the simulator): origin at the blade tip centre, x = normal of the blade's
    front face (push direction), y = along the blade's width, z = from the tip toward the handle.
    The default mounts the shovel straight on the flange, tip 0.18 m out: tool = flange rotated
    180° about x, so the neutral tool orientation (tool z up) has the flange pointing down.
    """

    flange_T_tool: Transform = field(default_factory=lambda: Transform((0.0, 0.0, 0.18), (math.pi, 0.0, 0.0)))
    blade_width_m: float = 0.06
    blade_length_m: float = 0.08

    def __post_init__(self) -> None:
        _positive(self, "blade_width_m", "blade_length_m")


@dataclass(frozen=True)
class ContainerConfig:
    """The soil container: its pose ``base ← container`` and inner size (x length, y width, z height).

    Container frame: x along the length (push direction), z up, origin at the inner floor corner.
    The default puts it on the robot's table in front of the base, centred on the base's x axis,
    0.30–0.54 m out: comfortably inside the UR5e's reach with the flange pointing down.
    """

    base_T_container: Transform = field(default_factory=lambda: Transform((0.30, -0.06, 0.0)))
    size_m: tuple[float, float, float] = (0.24, 0.12, 0.12)

    def __post_init__(self) -> None:
        object.__setattr__(self, "size_m", _vector("ContainerConfig.size_m", self.size_m, 3))
        _positive(self, "size_m")


@dataclass(frozen=True)
class CartesianConfig:
    """Limits of the smoothed tool motion (norms along the path).

    Velocities default to the waypoint path's own (the simulator's fixed velocities), so the real
    motion takes about as long as the simulated one; ``max_*velocity`` cap them.
    """

    max_velocity_mps: float = 0.25
    max_acceleration_mps2: float = 0.5
    max_jerk_mps3: float = 5.0
    max_angular_velocity_radps: float = 1.5
    max_angular_acceleration_radps2: float = 2.0
    max_angular_jerk_radps3: float = 20.0

    def __post_init__(self) -> None:
        _positive(self, *(f.name for f in dataclasses.fields(self)))


@dataclass(frozen=True)
class IKConfig:
    """Damped-least-squares IK constants (see :func:`hw.kinematics.solve_ik`)."""

    eps_position_m: float = 1e-8  # 10 nm: far below the 0.1 mm required, finite differences stay clean
    eps_rotation_rad: float = 1e-8
    max_iterations: int = 100
    damping: float = 1e-8  # λ² added to J·Jᵀ
    max_step_rad: float = 0.5  # largest joint change per iteration, keeps far seeds on their branch
    min_singular_value: float = 1e-3  # below this σ_min of the tool Jacobian a target counts as singular
    # Along a path: largest joint change between consecutive samples before it counts as a flip.
    max_joint_step_rad: float = 0.05

    def __post_init__(self) -> None:
        _positive(self, "eps_position_m", "eps_rotation_rad", "damping", "max_step_rad", "min_singular_value",
                  "max_joint_step_rad")
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise ConfigError(f"IKConfig.max_iterations must be an integer >= 1, got {self.max_iterations!r}")


@dataclass(frozen=True)
class SafetyConfig:
    """Checks every trajectory must pass before the robot moves (see :mod:`hw.safety`)."""

    workspace_min_m: tuple[float, float, float] = (0.10, -0.35, -0.005)  # TCP box in the base frame
    workspace_max_m: tuple[float, float, float] = (0.75, 0.35, 0.55)
    joint_margin_rad: float = 0.05  # distance kept from every joint position limit
    max_tcp_speed_mps: float = 0.25
    wall_clearance_m: float = 0.005  # blade to container walls, while below the wall tops
    floor_clearance_m: float = 0.0  # blade to container floor (0: may touch the floor)
    max_duration_s: float = 60.0
    start_tolerance_rad: float = 0.01  # robot must be this close to the trajectory's first sample

    def __post_init__(self) -> None:
        lo = _vector("SafetyConfig.workspace_min_m", self.workspace_min_m, 3)
        hi = _vector("SafetyConfig.workspace_max_m", self.workspace_max_m, 3)
        object.__setattr__(self, "workspace_min_m", lo)
        object.__setattr__(self, "workspace_max_m", hi)
        if any(a >= b for a, b in zip(lo, hi, strict=True)):
            raise ConfigError(f"SafetyConfig.workspace_min_m must be below workspace_max_m, got {lo}, {hi}")
        _positive(self, "max_tcp_speed_mps", "max_duration_s", "start_tolerance_rad")
        for name in ("joint_margin_rad", "wall_clearance_m", "floor_clearance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"SafetyConfig.{name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True)
class CellConfig:
    """The whole robot cell. ``control_rate_hz`` is the rate trajectories are sampled at (UR: 500 Hz)."""

    joint_limits: JointLimits = field(default_factory=JointLimits)
    tool: ToolConfig = field(default_factory=ToolConfig)
    container: ContainerConfig = field(default_factory=ContainerConfig)
    cartesian: CartesianConfig = field(default_factory=CartesianConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    control_rate_hz: float = 500.0
    # Elbow up, wrist down, tool neutral 0.20 m above the container floor centre (default cell);
    # seeds IK when no current configuration is given.
    home_q_rad: tuple[float, ...] = (0.323, -1.38, -2.0199, -1.3125, 1.5708, -1.2478)
    approach_height_m: float = 0.05  # approaches travel this far above the wall tops

    def __post_init__(self) -> None:
        _positive(self, "control_rate_hz", "approach_height_m")
        object.__setattr__(self, "home_q_rad", _vector("CellConfig.home_q_rad", self.home_q_rad, 6))

    @property
    def dt_s(self) -> float:
        return 1.0 / self.control_rate_hz


def _build(cls: type, data: dict, where: str) -> Any:
    """Build dataclass ``cls`` from a TOML table, recursing into nested dataclasses."""
    if not isinstance(data, dict):
        raise ConfigError(f"[{where}] must be a table, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(fields)
    if unknown:
        raise ConfigError(f"[{where}] has unknown key(s) {sorted(unknown)}; allowed: {sorted(fields)}")
    kwargs = {}
    for name, value in data.items():
        ftype = fields[name].type
        sub = _NESTED.get(ftype) if isinstance(ftype, str) else None
        kwargs[name] = _build(sub, value, f"{where}.{name}") if sub is not None else value
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise ConfigError(f"[{where}] {e}") from e


_NESTED = {c.__name__: c for c in (Transform, JointLimits, ToolConfig, ContainerConfig, CartesianConfig,
                                   IKConfig, SafetyConfig)}


def load_cell_config(path: str | Path | None = None) -> CellConfig:
    """Read a cell configuration from TOML (default: the shipped ``hw/defaults/cell.toml``)."""
    data = read_toml(path if path is not None else DEFAULT_CELL_CONFIG, "cell config")
    return _build(CellConfig, data, "cell")
