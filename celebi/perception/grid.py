"""`HeightMapGrid`: the one description of a height-map raster in the container frame.

Shared by the simulator (initial surfaces, heights from particles), the camera side (heights
from point clouds) and calibration, so that a height map from any source lines up cell for cell.
Cell ``(i, j)`` covers ``x ∈ [x0 + i·c, x0 + (i+1)·c)`` and ``y ∈ [y0 + j·c, y0 + (j+1)·c)``:
arrays are indexed ``[ix, iy]`` (x first), heights are metres above the container floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from celebi.errors import ConfigError


@dataclass(frozen=True)
class HeightMapGrid:
    """A regular raster: ``origin`` (x0, y0) in metres, square ``cell_size`` in metres, ``shape`` (nx, ny)."""

    origin: tuple[float, float]
    cell_size: float
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        origin = tuple(float(v) for v in self.origin)
        if len(origin) != 2 or not all(math.isfinite(v) for v in origin):
            raise ConfigError(f"HeightMapGrid.origin must be two finite numbers, got {self.origin}")
        if not (math.isfinite(self.cell_size) and self.cell_size > 0):
            raise ConfigError(f"HeightMapGrid.cell_size must be > 0 m, got {self.cell_size}")
        shape = tuple(int(v) for v in self.shape)
        if len(shape) != 2 or min(shape) < 1:
            raise ConfigError(f"HeightMapGrid.shape must be two integers >= 1, got {self.shape}")
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "cell_size", float(self.cell_size))
        object.__setattr__(self, "shape", shape)

    @classmethod
    def covering(cls, size_xy: tuple[float, float], cell_size: float,
                 origin: tuple[float, float] = (0.0, 0.0)) -> HeightMapGrid:
        """The grid of square cells that covers a rectangle of ``size_xy`` metres from ``origin``."""
        shape = tuple(max(1, int(round(s / cell_size))) for s in size_xy)
        return cls(origin=origin, cell_size=cell_size, shape=shape)

    @property
    def extent(self) -> tuple[float, float]:
        """Size (m) of the covered rectangle along x and y."""
        return (self.shape[0] * self.cell_size, self.shape[1] * self.cell_size)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """x and y coordinates (m) of the cell centres, shapes (nx,) and (ny,)."""
        c = self.cell_size
        xs = self.origin[0] + (np.arange(self.shape[0]) + 0.5) * c
        ys = self.origin[1] + (np.arange(self.shape[1]) + 0.5) * c
        return xs, ys

    def cell_index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell indices (ix, iy) of points ``xy`` (…×2) and a mask of the points inside the grid."""
        xy = np.asarray(xy, dtype=float)
        ix = np.floor((xy[..., 0] - self.origin[0]) / self.cell_size).astype(np.int64)
        iy = np.floor((xy[..., 1] - self.origin[1]) / self.cell_size).astype(np.int64)
        inside = (ix >= 0) & (ix < self.shape[0]) & (iy >= 0) & (iy < self.shape[1])
        return ix, iy, inside

    def check(self, heights: np.ndarray, name: str = "height map") -> np.ndarray:
        """Return ``heights`` as a float array after checking it matches this grid's shape."""
        heights = np.asarray(heights, dtype=float)
        if heights.shape != self.shape:
            raise ConfigError(f"{name} has shape {heights.shape}, expected {self.shape} for this grid")
        return heights

    def to_dict(self) -> dict:
        return {"origin": list(self.origin), "cell_size": self.cell_size, "shape": list(self.shape)}

    @classmethod
    def from_dict(cls, data: dict) -> HeightMapGrid:
        try:
            return cls(tuple(data["origin"]), float(data["cell_size"]), tuple(data["shape"]))
        except KeyError as e:
            raise ConfigError(f"HeightMapGrid is missing the field {e.args[0]!r}") from e
