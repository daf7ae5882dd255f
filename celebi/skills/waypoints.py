"""Tool waypoints: the one path description shared by the simulator and the robot.

A skill turns Θ into a list of tool poses in the **container frame** (x along the container's
length = the push direction, z up, origin at a floor corner). The simulator follows the
straight segments between them at fixed velocities; the hardware layer smooths the very same
poses with Ruckig and solves IK for them. Keeping one serialisable type guarantees that what is
optimised is what is executed.

Orientation is a rotation vector (axis · angle, radians) of the tool frame expressed in the
container frame, the convention of UR controllers and of `scipy.spatial.transform.Rotation`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from celebi.errors import ConfigError


def _finite_triple(name: str, values) -> tuple[float, float, float]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (3,):
        raise ConfigError(f"{name} must have 3 components, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be finite, got {arr.tolist()}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class ToolPose:
    """Pose of the tool frame in the container frame: position (m) and rotation vector (rad)."""

    position: tuple[float, float, float]
    rotvec: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _finite_triple("position", self.position))
        object.__setattr__(self, "rotvec", _finite_triple("rotvec", self.rotvec))

    @property
    def rotation(self) -> np.ndarray:
        """3×3 rotation matrix whose columns are the tool axes in the container frame."""
        return Rotation.from_rotvec(self.rotvec).as_matrix()

    def matrix(self) -> np.ndarray:
        """4×4 homogeneous transform container ← tool."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.position
        return T

    @classmethod
    def from_matrix(cls, T: np.ndarray) -> ToolPose:
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4):
            raise ConfigError(f"pose matrix must be 4x4, got {T.shape}")
        return cls(tuple(T[:3, 3]), tuple(Rotation.from_matrix(T[:3, :3]).as_rotvec()))

    def to_dict(self) -> dict:
        return {"position": list(self.position), "rotvec": list(self.rotvec)}

    @classmethod
    def from_dict(cls, data: dict) -> ToolPose:
        try:
            return cls(data["position"], data.get("rotvec", (0.0, 0.0, 0.0)))
        except KeyError as e:
            raise ConfigError(f"tool pose is missing the field {e.args[0]!r}") from e


@dataclass(frozen=True)
class Waypoint:
    """A tool pose reached at the end of a skill stage (``stage`` names that stage)."""

    pose: ToolPose
    stage: str

    def to_dict(self) -> dict:
        return {"stage": self.stage, **self.pose.to_dict()}

    @classmethod
    def from_dict(cls, data: dict) -> Waypoint:
        if "stage" not in data:
            raise ConfigError("waypoint is missing the field 'stage'")
        return cls(ToolPose.from_dict(data), str(data["stage"]))


@dataclass(frozen=True)
class WaypointPath:
    """An ordered tool path in the container frame, the first waypoint being the start pose.

    ``translational_speed_mps`` and ``rotational_speed_radps`` are the fixed velocities the
    simulator moves at between waypoints; the robot side reports its own timing against them.
    """

    skill: str
    waypoints: tuple[Waypoint, ...]
    translational_speed_mps: float
    rotational_speed_radps: float
    frame: str = field(default="container")

    def __post_init__(self) -> None:
        object.__setattr__(self, "waypoints", tuple(self.waypoints))
        if len(self.waypoints) < 2:
            raise ConfigError(f"a waypoint path needs at least 2 waypoints, got {len(self.waypoints)}")
        for name in ("translational_speed_mps", "rotational_speed_radps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a finite value > 0, got {value}")
        if self.frame != "container":
            raise ConfigError(f"frame must be 'container', got {self.frame!r}")

    @property
    def poses(self) -> list[ToolPose]:
        return [w.pose for w in self.waypoints]

    def to_dict(self) -> dict:
        return {
            "skill": self.skill,
            "frame": self.frame,
            "translational_speed_mps": self.translational_speed_mps,
            "rotational_speed_radps": self.rotational_speed_radps,
            "waypoints": [w.to_dict() for w in self.waypoints],
        }

    @classmethod
    def from_dict(cls, data: dict) -> WaypointPath:
        missing = {"skill", "waypoints", "translational_speed_mps", "rotational_speed_radps"} - set(data)
        if missing:
            raise ConfigError(f"waypoint path is missing the field(s) {sorted(missing)}")
        return cls(
            skill=str(data["skill"]),
            waypoints=tuple(Waypoint.from_dict(w) for w in data["waypoints"]),
            translational_speed_mps=float(data["translational_speed_mps"]),
            rotational_speed_radps=float(data["rotational_speed_radps"]),
            frame=str(data.get("frame", "container")),
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_json(cls, text: str) -> WaypointPath:
        return cls.from_dict(json.loads(text))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> WaypointPath:
        return cls.from_json(Path(path).read_text())
