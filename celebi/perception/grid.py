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

#: Cells of the default map (m): close to a Zivid/RealSense footprint over the default container.
DEFAULT_CELL_SIZE_M = 0.005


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

    def cells_near(self, xy: np.ndarray, reach_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every (point, cell) pair whose offset ``xy − cell centre`` is under ``reach_m`` on both
        axes: the point's row, the flat cell index ``ix·ny + iy``, and the offsets (P, 2)."""
        xy = np.asarray(xy, dtype=float)
        c, r = self.cell_size, int(np.ceil(reach_m / self.cell_size)) + 1
        steps = np.arange(-r, r + 1)
        base = [np.floor((xy[:, a] - self.origin[a]) / c - 0.5).astype(np.int64) for a in range(2)]
        ix, iy = np.broadcast_arrays(base[0][:, None, None] + steps[None, :, None],
                                     base[1][:, None, None] + steps[None, None, :])
        dx = xy[:, 0, None, None] - (self.origin[0] + (ix + 0.5) * c)
        dy = xy[:, 1, None, None] - (self.origin[1] + (iy + 0.5) * c)
        keep = ((np.abs(dx) < reach_m) & (np.abs(dy) < reach_m)
                & (ix >= 0) & (ix < self.shape[0]) & (iy >= 0) & (iy < self.shape[1]))
        rows = np.broadcast_to(np.arange(len(xy))[:, None, None], ix.shape)[keep]
        return rows, (ix * self.shape[1] + iy)[keep], np.stack([dx[keep], dy[keep]], axis=1)

    def sample(self, heights: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """``heights`` (this grid's shape) interpolated bilinearly between cell centres at points
        ``xy`` (…×2); beyond the outer cell centres the edge cells' values hold."""
        heights = self.check(heights)
        xy = np.asarray(xy, dtype=float)
        out = []
        for axis in range(2):
            f = (xy[..., axis] - self.origin[axis]) / self.cell_size - 0.5
            f = np.clip(f, 0.0, self.shape[axis] - 1.0)
            i0 = np.minimum(np.floor(f).astype(np.int64), max(self.shape[axis] - 2, 0))
            out.append((i0, f - i0))
        (i, fx), (j, fy) = out
        i1, j1 = np.minimum(i + 1, self.shape[0] - 1), np.minimum(j + 1, self.shape[1] - 1)
        return ((1 - fx) * (1 - fy) * heights[i, j] + fx * (1 - fy) * heights[i1, j]
                + (1 - fx) * fy * heights[i, j1] + fx * fy * heights[i1, j1])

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


def default_grid(container_xy: tuple[float, float] | None = None,
                 cell_size_m: float = DEFAULT_CELL_SIZE_M) -> HeightMapGrid:
    """The grid with 5 mm cells covering the container floor: ``container_xy`` (m), by default the
    default cell's container (48 × 24 cells)."""
    if container_xy is None:
        from celebi.cell import load_cell

        container_xy = load_cell().container.size[:2]
    return HeightMapGrid.covering(tuple(container_xy), cell_size_m)
