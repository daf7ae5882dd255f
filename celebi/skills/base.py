"""What every skill shares: its parameter names, its configuration, its cell and Θ → `SkillPlan`."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from celebi.cell import Cell, load_cell
from celebi.geometry import Pose, WaypointPath
from celebi.skills.config import ParamRange, SkillConfig, check_theta
from celebi.skills.controls import ControlSequence, SkillPlan, Stage


class Skill(ABC):
    """Maps a bounded parameter vector Θ ∈ [-1, 1]^n to tool stages (the paper's g(·))."""

    name: str
    param_names: tuple[str, ...]
    #: parameter name → the config field holding its `ParamRange` (the unit is in the field name)
    param_fields: dict[str, str]

    def __init__(self, config: SkillConfig, cell: Cell | None = None) -> None:
        if config.skill != self.name:
            raise TypeError(
                f"{type(self).__name__} needs a '{self.name}' configuration, got '{config.skill}'"
            )
        self.config = config
        self.cell = cell if cell is not None else load_cell()
        #: the start pose in the container frame, placed by the config relative to the cell's container
        self.start: Pose = config.start.pose_in(self.cell.container)

    def digest(self) -> str:
        """A short hash of what decides the skill's path from Θ: its configuration and its cell. Two
        processes whose skills have the same digest turn the same Θ into the same path."""
        import hashlib

        text = self.name + self.config.model_dump_json() + self.cell.model_dump_json()
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def param_range(self, name: str) -> ParamRange:
        """The physical range of θ_name (its TOML table, e.g. ``[move_m]``)."""
        return getattr(self.config, self.param_fields[name])

    def physical(self, theta) -> dict[str, float]:
        """Θ as physical values keyed by parameter name (metres / radians)."""
        theta = check_theta(theta, self.param_names, self.name)
        return {n: float(self.param_range(n).value(t)) for n, t in zip(self.param_names, theta, strict=True)}

    def plan(self, theta) -> SkillPlan:
        """The skill at Θ: start pose and stages (raises `ConfigError` naming a bad θ)."""
        theta = check_theta(theta, self.param_names, self.name)
        values = self.physical(theta)
        slopes = {n: self.param_range(n).slope for n in self.param_names}
        return SkillPlan(
            skill=self.name,
            theta=theta,
            start=self.start,
            stages=tuple(self._stages(values, slopes)),
            motion=self.config.motion,
        )

    def waypoints(self, theta) -> WaypointPath:
        return self.plan(theta).waypoints()

    def controls(self, theta) -> ControlSequence:
        return self.plan(theta).controls()

    @abstractmethod
    def _stages(self, values: dict[str, float], slopes: dict[str, float]) -> list[Stage]:
        """The stages at physical ``values``; derivatives use the linear map's ``slopes``."""

    def _stage(self, name: str, translation, rotation, d_translation=None, d_rotation=None) -> Stage:
        n = self.n_params
        return Stage(
            name=name,
            translation=np.asarray(translation, dtype=float),
            rotation=np.asarray(rotation, dtype=float),
            d_translation=np.zeros((3, n)) if d_translation is None else d_translation,
            d_rotation=np.zeros((3, n)) if d_rotation is None else d_rotation,
        )

    def _column(self, name: str, vector) -> np.ndarray:
        """A (3, n_theta) derivative with ``vector`` in the column of parameter ``name``."""
        d = np.zeros((3, self.n_params))
        d[:, self.param_names.index(name)] = vector
        return d
