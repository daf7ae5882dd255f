"""One execution of a skill as identification reads it: the soil before, the tool's path, the soil after.

An execution is what the robot did and what the camera saw, in the container frame:

- ``heights_before`` and ``heights_after`` (nx, ny, metres above the floor) on one
  `HeightMapGrid`: the measured surface before the skill and after it (the model's start soil is
  reconstructed from the first, `celebi.perception.reconstruct`; the second is what the
  simulated surface is compared with);
- ``tool_poses`` (T+1, 4, 4): the tool's container-frame poses (tool frame as in docs/simulator.md)
  at every ``dt_s`` seconds, the first one where the path starts. The simulator steps between
  consecutive poses (`celebi.sim.kinematics.controls_from_poses`), so ``dt_s`` must equal the
  model scene's control step.

**File format** (``.npz``, `save_execution` / `load_execution`; a recording's reader writes the
same arrays): ``heights_before`` (nx, ny) float, ``heights_after`` (nx, ny) float,
``tool_poses`` (T+1, 4, 4) float, ``grid_origin`` (2,) m, ``grid_cell_size`` () m, ``dt_s`` () s,
and optionally ``name`` (a string) and ``meta`` (a JSON object as a string: where it came from, the
skill's Θ, the world's parameters when it was simulated). Grid shape is the height maps' shape.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from celebi.errors import ConfigError
from celebi.perception.grid import HeightMapGrid

REQUIRED = ("heights_before", "heights_after", "tool_poses", "grid_origin", "grid_cell_size", "dt_s")


@dataclass(frozen=True)
class Execution:
    """A skill's execution: the measured soil before and after it and the tool path between them."""

    name: str
    grid: HeightMapGrid
    heights_before: np.ndarray
    heights_after: np.ndarray
    tool_poses: np.ndarray
    dt_s: float
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key in ("heights_before", "heights_after"):
            value = np.asarray(getattr(self, key), dtype=float)
            if value.shape != self.grid.shape:
                raise ConfigError(f"execution {self.name!r}: {key} has shape {value.shape}, the grid's is "
                                  f"{self.grid.shape}")
            if not np.all(np.isfinite(value)):
                raise ConfigError(f"execution {self.name!r}: {key} has NaN or infinite cells; "
                                  "fill them first")
            object.__setattr__(self, key, value)
        poses = np.asarray(self.tool_poses, dtype=float)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) < 2:
            raise ConfigError(f"execution {self.name!r}: tool_poses must have shape (T+1 >= 2, 4, 4), got "
                              f"{poses.shape}")
        if not np.all(np.isfinite(poses)):
            raise ConfigError(f"execution {self.name!r}: tool_poses must be finite")
        R = poses[:, :3, :3]
        if np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max() > 1e-6:
            raise ConfigError(f"execution {self.name!r}: tool_poses must be rigid transforms (orthonormal "
                              "rotations)")
        object.__setattr__(self, "tool_poses", poses)
        if not (np.isfinite(self.dt_s) and self.dt_s > 0):
            raise ConfigError(f"execution {self.name!r}: dt_s must be > 0 s, got {self.dt_s}")
        object.__setattr__(self, "dt_s", float(self.dt_s))

    @property
    def steps(self) -> int:
        """Control steps of the path."""
        return len(self.tool_poses) - 1


def save_execution(path: str | Path, execution: Execution) -> Path:
    """Write ``execution`` in the documented ``.npz`` format (module docstring)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    g = execution.grid
    np.savez_compressed(path, heights_before=execution.heights_before, heights_after=execution.heights_after,
                        tool_poses=execution.tool_poses, grid_origin=np.array(g.origin),
                        grid_cell_size=np.array(g.cell_size), dt_s=np.array(execution.dt_s),
                        name=np.array(execution.name), meta=np.array(json.dumps(execution.meta)))
    return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")


def load_execution(path: str | Path) -> Execution:
    """Read an execution file (`save_execution`'s format); a missing or malformed array is a
    `ConfigError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"execution file {path} does not exist")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ConfigError(f"execution file {path} is not a readable .npz: {e}") from None
    with data:
        missing = [k for k in REQUIRED if k not in data.files]
        if missing:
            raise ConfigError(f"execution file {path} lacks {missing}; an execution holds {list(REQUIRED)} "
                              "(+ optional name, meta)")
        before = np.asarray(data["heights_before"], dtype=float)
        origin = np.asarray(data["grid_origin"], dtype=float).reshape(-1)
        if origin.shape != (2,):
            raise ConfigError(f"execution file {path}: grid_origin must hold 2 numbers, got {origin.shape}")
        if before.ndim != 2:
            raise ConfigError(f"execution file {path}: heights_before must be 2-D, got {before.shape}")
        grid = HeightMapGrid((float(origin[0]), float(origin[1])), float(data["grid_cell_size"]),
                             before.shape)
        name = str(data["name"]) if "name" in data.files else path.stem
        try:
            meta = json.loads(str(data["meta"])) if "meta" in data.files else {}
        except json.JSONDecodeError as e:
            raise ConfigError(f"execution file {path}: meta is not JSON: {e}") from None
        return Execution(name=name, grid=grid, heights_before=before,
                         heights_after=np.asarray(data["heights_after"], dtype=float),
                         tool_poses=np.asarray(data["tool_poses"], dtype=float),
                         dt_s=float(data["dt_s"]), meta=meta if isinstance(meta, dict) else {"meta": meta})
