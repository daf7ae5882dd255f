"""Rigid poses, boxes and tool paths: the geometry every layer of Celebi speaks.

A leaf module (numpy and scipy only, nothing else of Celebi but its errors), so the simulator,
the skills, perception and the hardware layer can share one pose type without depending on
each other.

- `Pose`: a rigid transform ``parent ← child`` (position in metres, rotation vector in radians,
  the convention of UR controllers and of `scipy.spatial.transform.Rotation`). Names say which
  frames it connects: ``base_T_container``, ``flange_T_tool``; a tool pose in the container frame
  is ``container_T_tool``. ``a_T_b @ b_T_c`` is ``a_T_c``.
- `Box`: an oriented box (centre, half extents) in some frame; the shovel is a union of them.
- `Waypoint` and `WaypointPath`: the tool poses a skill passes through, in the **container
  frame** (x along the container's length = the push direction, z up, origin at a floor
  corner), with the fixed speeds and the control step ``dt_s`` at which the simulator follows
  them. `motion_steps` is the one rule that turns a straight move into control steps, used by
  the skills (per stage) and by the robot side (to compare its timing with the simulator's).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from celebi.errors import ConfigError

POSE_KEYS = ("position", "rotvec")


def _finite_triple(name: str, values) -> tuple[float, float, float]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (3,):
        raise ConfigError(f"{name} must have 3 components, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be finite, got {arr.tolist()}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class Pose:
    """Rigid transform ``parent ← child``: ``position`` (m) of the child's origin and ``rotvec``
    (rad, axis · angle) of its axes, both in the parent frame. ``Pose()`` is the identity.

    In TOML a pose is a table ``{position = [x, y, z], rotvec = [rx, ry, rz]}`` (``rotvec`` may
    be left out); pydantic configs accept it as a field type.
    """

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotvec: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _finite_triple("position", self.position))
        object.__setattr__(self, "rotvec", _finite_triple("rotvec", self.rotvec))

    @property
    def rotation(self) -> np.ndarray:
        """3×3 rotation matrix whose columns are the child's axes in the parent frame."""
        return Rotation.from_rotvec(self.rotvec).as_matrix()

    def matrix(self) -> np.ndarray:
        """4×4 homogeneous transform parent ← child."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.position
        return T

    @classmethod
    def from_matrix(cls, T: np.ndarray) -> Pose:
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4):
            raise ConfigError(f"pose matrix must be 4x4, got {T.shape}")
        return cls(tuple(T[:3, 3]), tuple(Rotation.from_matrix(T[:3, :3]).as_rotvec()))

    def __matmul__(self, other: Pose) -> Pose:
        """Composition: ``a_T_b @ b_T_c = a_T_c``."""
        if not isinstance(other, Pose):
            return NotImplemented
        return Pose.from_matrix(self.matrix() @ other.matrix())

    def inverse(self) -> Pose:
        """``b_T_a`` for ``a_T_b``."""
        R = self.rotation
        return Pose(tuple(-R.T @ np.asarray(self.position)), tuple(-np.asarray(self.rotvec)))

    def apply(self, points) -> np.ndarray:
        """Points (…, 3) given in the child frame, expressed in the parent frame."""
        return np.asarray(points, dtype=float) @ self.rotation.T + np.asarray(self.position)

    def to_dict(self) -> dict:
        return {"position": list(self.position), "rotvec": list(self.rotvec)}

    @classmethod
    def from_dict(cls, data: dict) -> Pose:
        if not isinstance(data, dict):
            raise ConfigError(f"a pose must be a table with keys {list(POSE_KEYS)}, got {data!r}")
        unknown = sorted(set(data) - set(POSE_KEYS))
        if unknown:
            raise ConfigError(f"unknown pose key(s) {unknown}; allowed: position (m), rotvec (rad)")
        if "position" not in data:
            raise ConfigError("a pose needs 'position' (m); 'rotvec' (rad) defaults to no rotation")
        return cls(data["position"], data.get("rotvec", (0.0, 0.0, 0.0)))

    # pydantic: configs may declare a field of type Pose; TOML tables become Poses, dumps become tables.
    @classmethod
    def __get_pydantic_core_schema__(cls, source, handler):
        from pydantic_core import core_schema

        def validate(value) -> Pose:
            return value if isinstance(value, Pose) else cls.from_dict(value)

        return core_schema.no_info_plain_validator_function(
            validate, serialization=core_schema.plain_serializer_function_ser_schema(lambda p: p.to_dict())
        )

    @classmethod
    def __get_pydantic_json_schema__(cls, core_schema, handler) -> dict:
        vec3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
        return {"type": "object", "properties": {"position": vec3, "rotvec": vec3}, "required": ["position"],
                "additionalProperties": False}


@dataclass(frozen=True)
class Box:
    """An oriented box: ``centre`` and ``half`` extents (m) along the axes of its frame; ``name`` says
    which part of a solid it is (e.g. ``"side_plate_left"``)."""

    name: str
    centre: tuple[float, float, float]
    half: tuple[float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", _finite_triple(f"{self.name}.centre", self.centre))
        object.__setattr__(self, "half", _finite_triple(f"{self.name}.half", self.half))
        if min(self.half) <= 0:
            raise ConfigError(f"box {self.name!r} needs half extents > 0 m, got {self.half}")

    def corners(self) -> np.ndarray:
        """The 8 corners (8, 3); corner k has sign (−1)^bit of k along each axis."""
        signs = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)], dtype=float) * 2 - 1
        return np.asarray(self.centre) + signs * np.asarray(self.half)

    @staticmethod
    def edges() -> np.ndarray:
        """The 12 edges as pairs of indices into `corners` (corners differing in one bit)."""
        return np.array([(k, k | 1 << a) for k in range(8) for a in range(3) if not k >> a & 1])


MAX_MOTION_STEPS = 1e9  # steps of one straight move: far beyond any path a robot would follow


def motion_steps(
    distance_m: float, angle_rad: float, translational_speed_mps: float, rotational_speed_radps: float,
    dt_s: float,
) -> int:
    """Control steps of one straight move at fixed speeds (DESIGN §2):
    ``max(1, round(max(|Δp| / (v Δt), |Δφ| / (ω Δt))))`` — the slower of translation and rotation decides."""
    n_t = abs(distance_m) / (translational_speed_mps * dt_s)
    n_r = abs(angle_rad) / (rotational_speed_radps * dt_s)
    n = max(n_t, n_r)
    if not math.isfinite(n) or n > MAX_MOTION_STEPS:
        raise ConfigError(f"a move of {distance_m:g} m and {angle_rad:g} rad at {translational_speed_mps:g} "
                          f"m/s, {rotational_speed_radps:g} rad/s in steps of {dt_s:g} s would take {n:g} "
                          f"steps (at most {MAX_MOTION_STEPS:g})")
    return max(1, int(round(n)))


@dataclass(frozen=True)
class Waypoint:
    """A tool pose (``container_T_tool``) reached at the end of a skill stage (``stage`` names it)."""

    pose: Pose
    stage: str

    def to_dict(self) -> dict:
        return {"stage": self.stage, **self.pose.to_dict()}

    @classmethod
    def from_dict(cls, data: dict) -> Waypoint:
        if "stage" not in data:
            raise ConfigError("waypoint is missing the field 'stage'")
        return cls(Pose.from_dict({k: v for k, v in data.items() if k != "stage"}), str(data["stage"]))


_PATH_FIELDS = ("skill", "waypoints", "translational_speed_mps", "rotational_speed_radps", "dt_s")


@dataclass(frozen=True)
class WaypointPath:
    """An ordered tool path in the container frame, the first waypoint being the start pose.

    The simulator moves between consecutive waypoints in straight lines at
    ``translational_speed_mps`` and ``rotational_speed_radps``, in control steps of ``dt_s``
    seconds (`segment_steps`); the robot side follows the same segments and reports its own
    timing against `simulated_duration_s`.
    """

    skill: str
    waypoints: tuple[Waypoint, ...]
    translational_speed_mps: float
    rotational_speed_radps: float
    dt_s: float
    frame: str = field(default="container")

    def __post_init__(self) -> None:
        object.__setattr__(self, "waypoints", tuple(self.waypoints))
        if len(self.waypoints) < 2:
            raise ConfigError(f"a waypoint path needs at least 2 waypoints, got {len(self.waypoints)}")
        for name in ("translational_speed_mps", "rotational_speed_radps", "dt_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a finite value > 0, got {value!r}")
        if self.frame != "container":
            raise ConfigError(f"frame must be 'container', got {self.frame!r}")

    @property
    def poses(self) -> list[Pose]:
        return [w.pose for w in self.waypoints]

    @property
    def stages(self) -> list[str]:
        """Names of the segments (the stage each waypoint after the first ends)."""
        return [w.stage for w in self.waypoints[1:]]

    def segments(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per segment: the translation (3,) in the container frame and the rotation vector (3,)
        ``Log(R_aᵀ R_b)`` in the tool frame at the segment's start."""
        out = []
        for a, b in zip(self.poses[:-1], self.poses[1:], strict=True):
            dp = np.subtract(b.position, a.position)
            r = (Rotation.from_rotvec(a.rotvec).inv() * Rotation.from_rotvec(b.rotvec)).as_rotvec()
            out.append((dp, r))
        return out

    def segment_steps(self) -> tuple[int, ...]:
        """Control steps the simulator takes on each segment (`motion_steps`)."""
        return tuple(
            motion_steps(float(np.linalg.norm(dp)), float(np.linalg.norm(r)), self.translational_speed_mps,
                         self.rotational_speed_radps, self.dt_s)
            for dp, r in self.segments()
        )

    @property
    def simulated_duration_s(self) -> float:
        """How long the simulator takes to follow the path: all segment steps × ``dt_s``."""
        return sum(self.segment_steps()) * self.dt_s

    def to_dict(self) -> dict:
        return {
            "skill": self.skill,
            "frame": self.frame,
            "translational_speed_mps": self.translational_speed_mps,
            "rotational_speed_radps": self.rotational_speed_radps,
            "dt_s": self.dt_s,
            "waypoints": [w.to_dict() for w in self.waypoints],
        }

    @classmethod
    def from_dict(cls, data: dict) -> WaypointPath:
        if not isinstance(data, dict):
            raise ConfigError(f"a waypoint path must be an object, got {type(data).__name__}")
        missing = sorted(set(_PATH_FIELDS) - set(data))
        if missing:
            raise ConfigError(f"waypoint path is missing the field(s) {missing}")
        unknown = sorted(set(data) - set(_PATH_FIELDS) - {"frame"})
        if unknown:
            allowed = [*_PATH_FIELDS, "frame"]
            raise ConfigError(f"waypoint path has unknown field(s) {unknown}; allowed: {allowed}")
        return cls(
            skill=str(data["skill"]),
            waypoints=tuple(Waypoint.from_dict(w) for w in data["waypoints"]),
            translational_speed_mps=data["translational_speed_mps"],
            rotational_speed_radps=data["rotational_speed_radps"],
            dt_s=data["dt_s"],
            frame=str(data.get("frame", "container")),
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_json(cls, text: str) -> WaypointPath:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"waypoint path is not valid JSON: {e}") from None
        return cls.from_dict(data)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> WaypointPath:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"waypoint path file not found: {path}")
        try:
            return cls.from_json(path.read_text())
        except ConfigError as e:
            raise ConfigError(f"{path}: {e}") from None
