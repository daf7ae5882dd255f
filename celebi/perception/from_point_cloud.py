"""Height map from a measured point cloud in the container frame (the camera side).

Points come in the container frame, or in another frame with the pose that maps them there (e.g.
the camera frame with `celebi.cell.Cell.container_T_camera`). They are cropped to the grid and a
height band, optionally cleaned with Open3D's statistical outlier removal, and each cell takes a
high percentile of its points' z (robust to the flying pixels depth cameras produce at edges,
unlike the max). Cells with too few points are filled from the nearest measured cell, and the
fraction that had to be filled is reported so a caller can reject a bad frame. """

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from celebi.errors import ConfigError
from celebi.geometry import Pose
from celebi.perception.grid import HeightMapGrid


@dataclass(frozen=True)
class PointCloudHeightMap:
    """A height map measured on ``grid``: heights (m), points per cell, and which cells were filled."""

    grid: HeightMapGrid
    heights: np.ndarray
    counts: np.ndarray
    filled: np.ndarray

    @property
    def filled_fraction(self) -> float:
        """Fraction of cells with no (or too few) measurements, whose height was filled in."""
        return float(self.filled.mean())

    @property
    def coverage(self) -> float:
        return 1.0 - self.filled_fraction


def remove_outliers(points: np.ndarray, nb_neighbors: int = 20, std_ratio: float = 2.0) -> np.ndarray:
    """Drop points far from their neighbours (Open3D statistical outlier removal)."""
    import open3d as o3d  # imported here: loading Open3D costs a second and most callers skip this

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    _, kept = pcd.remove_statistical_outlier(nb_neighbors=nb_neighbors, std_ratio=std_ratio)
    return np.asarray(points)[np.asarray(kept, dtype=np.int64)]


def inside_container(points: np.ndarray, size, margin_m: float = 0.0) -> np.ndarray:
    """The points (N, 3, container frame) over the container's inner floor shrunk by ``margin_m``:
    not the walls' inner faces and tops a camera also sees (what stands over the soil — the shovel —
    is kept: a capture shows it)."""
    pts = np.asarray(points, dtype=np.float64)
    L, W = (float(v) for v in size[:2])
    if not (np.isfinite(margin_m) and 0.0 <= margin_m < min(L, W) / 2):
        raise ConfigError(f"margin_m must lie in [0, {min(L, W) / 2:g}) m, got {margin_m}")
    keep = ((pts[:, 0] >= margin_m) & (pts[:, 0] <= L - margin_m) & (pts[:, 1] >= margin_m)
            & (pts[:, 1] <= W - margin_m))
    return pts[keep]


def height_map_from_points(
    points: np.ndarray,
    grid: HeightMapGrid,
    *,
    percentile: float = 95.0,
    z_range_m: tuple[float, float] = (-0.01, 0.2),
    min_points: int = 1,
    outlier_neighbors: int | None = None,
    container_T_points: Pose | None = None,
) -> PointCloudHeightMap:
    """Per-cell robust height of ``points`` (N, 3), metres, in the container frame or, with
    ``container_T_points``, in the frame that pose maps into the container frame.

    ``percentile``: 100 is the max; the default 95 ignores the top 5 % of a cell's points.
    ``z_range_m``: points outside this band (below the floor, the tool, the camera's noise) are
    dropped. ``min_points``: cells with fewer points are filled. ``outlier_neighbors``: when set,
    run `remove_outliers` with that many neighbours first.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ConfigError(f"points must have shape (N, 3), got {pts.shape}")
    if not 0.0 <= percentile <= 100.0:
        raise ConfigError(f"percentile must lie in [0, 100], got {percentile}")
    if min_points < 1:
        raise ConfigError(f"min_points must be >= 1, got {min_points}")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if container_T_points is not None:
        pts = container_T_points.apply(pts)
    pts = pts[(pts[:, 2] >= z_range_m[0]) & (pts[:, 2] <= z_range_m[1])]
    ix, iy, inside = grid.cell_index(pts[:, :2])
    pts, ix, iy = pts[inside], ix[inside], iy[inside]
    if outlier_neighbors is not None and len(pts) > outlier_neighbors:
        pts = remove_outliers(pts, nb_neighbors=outlier_neighbors)
        ix, iy, _ = grid.cell_index(pts[:, :2])
    n_cells = grid.shape[0] * grid.shape[1]
    cell = ix * grid.shape[1] + iy
    counts = np.bincount(cell, minlength=n_cells)
    heights = np.full(n_cells, np.nan)
    if len(pts):
        order = np.lexsort((pts[:, 2], cell))           # by cell, then by height
        z_sorted, cell_sorted = pts[order, 2], cell[order]
        first = np.searchsorted(cell_sorted, np.arange(n_cells))
        has = counts >= min_points
        rank = first + np.round(percentile / 100.0 * (counts - 1)).astype(np.int64)
        heights[has] = z_sorted[rank[has]]
    measured = counts >= min_points
    if not measured.any():
        raise ConfigError("no point of the cloud falls inside the height-map grid and z range")
    heights = heights.reshape(grid.shape)
    measured = measured.reshape(grid.shape)
    filled = ~measured
    if filled.any():
        # nearest measured cell (Euclidean in cells) fills each empty one
        _, (ni, nj) = ndimage.distance_transform_edt(filled, return_indices=True)
        heights = heights[ni, nj]
    return PointCloudHeightMap(grid=grid, heights=heights, counts=counts.reshape(grid.shape), filled=filled)
