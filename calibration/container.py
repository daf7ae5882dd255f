"""The container frame from one point cloud of the flat-filled (or empty) container.

Seen from above, the soil (or the floor) is the largest plane: Open3D's RANSAC finds it, and its
inliers, laid flat in that plane, outline the container's inner rectangle (the soil meets the
walls). The rectangle's long side is the container's x (the push direction; its sign is the one
closer to the nominal frame's, so the back wall stays the back wall), the plane's normal is z, and
the origin is the inner floor corner. The floor is found from the rim — the wall tops, a second
plane parallel to the first, ``size z`` above the floor — or, where no rim is seen, from the
surface height the caller knows (0 for an empty container).

Edges are located where the inlier samples end, pushed out by half the sample spacing (a sample
stands for the patch around it), which removes the bias of half a pixel footprint per side.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibration.errors import CalibrationError
from celebi.cell import Cell

PLANE_THRESHOLD_M = 0.002
SURFACE_BAND_M = 0.01  # points this close to the plane are the surface (the rim stands higher)
MIN_RIM_POINTS = 200


@dataclass(frozen=True)
class ContainerSettings:
    surface_height_m: float | None = None  # the soil's height over the floor, where no rim is seen
    max_size_error_m: float = 0.004  # measured inner length/width vs the cell's size
    max_plane_sigma_m: float = 0.003  # the surface must be flat to this (σ about its plane)
    max_rim_tilt_deg: float = 1.0  # rim vs surface: not parallel means the fit is of something else


@dataclass(frozen=True)
class ContainerResult:
    """``base_T_container`` (4×4) and what it was measured from."""

    base_T_container: np.ndarray
    size_m: tuple[float, float]  # measured inner length (x) and width (y)
    surface_height_m: float  # the plane over the floor
    plane_sigma_m: float
    plane_inliers: int
    rim_points: int  # 0: no rim seen, the floor came from surface_height_m
    floor_from: str
    inlier_points: np.ndarray  # the surface's inliers (base frame), for the plot


def _plane(points: np.ndarray, threshold_m: float, seed: int) -> tuple[np.ndarray, float, np.ndarray]:
    """(n, d) with n·p + d = 0 and n up (+z of the base), and the inlier mask, by Open3D's RANSAC."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    o3d.utility.random.seed(seed)
    model, idx = pcd.segment_plane(distance_threshold=threshold_m, ransac_n=3, num_iterations=500)
    n, d = np.asarray(model[:3]), float(model[3])
    scale = np.linalg.norm(n)
    n, d = n / scale, d / scale
    if n[2] < 0:
        n, d = -n, -d
    mask = np.zeros(len(points), dtype=bool)
    mask[np.asarray(idx, dtype=int)] = True
    # least squares on the inliers (RANSAC's plane is a 3-point one)
    c = points[mask].mean(axis=0)
    n = np.linalg.eigh(np.cov((points[mask] - c).T))[1][:, 0]  # the direction of least spread
    n = n if n[2] > 0 else -n
    return n, -float(n @ c), mask


def _edges(uv: np.ndarray) -> tuple[float, float, float, float]:
    """(u_min, u_max, v_min, v_max) of the samples, each pushed out by half their spacing."""
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(uv).query(uv, k=2)
    half = 0.5 * float(np.median(dist[:, 1]))
    out = []
    for axis in (0, 1):
        other = uv[:, 1 - axis]
        bins = np.linspace(np.percentile(other, 5), np.percentile(other, 95), 21)
        idx = np.digitize(other, bins)
        lo = [uv[idx == k, axis].min() for k in range(1, 21) if np.any(idx == k)]
        hi = [uv[idx == k, axis].max() for k in range(1, 21) if np.any(idx == k)]
        out += [float(np.median(lo)) - half, float(np.median(hi)) + half]
    return out[0], out[1], out[2], out[3]


def fit_container(points_base: np.ndarray, cell: Cell, settings: ContainerSettings = ContainerSettings(),
                  seed: int = 0) -> ContainerResult:
    """``base_T_container`` from points (N, 3) in the robot base; `CalibrationError` naming the check
    that failed (too few points, a surface that is not flat, a size that is not the cell's, no floor)."""
    s = settings
    pts = np.asarray(points_base, dtype=float)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 1000:
        raise CalibrationError("points", f"{len(pts)} points, at least 1000 needed (is the container in "
                                         "view?)")
    n, d, inliers = _plane(pts, PLANE_THRESHOLD_M, seed)
    surface = pts[inliers]
    # the surface's roughness: of every point near the plane (not only RANSAC's inliers), robust to
    # the few on the walls' inner faces (1.4826 × the median absolute deviation: σ of a Gaussian)
    dist = pts @ n + d
    dist = dist[np.abs(dist) < SURFACE_BAND_M]
    rms = float(1.4826 * np.median(np.abs(dist - np.median(dist))))
    if rms > s.max_plane_sigma_m:
        raise CalibrationError("plane_sigma_m", f"the surface deviates {rms * 1e3:.2f} mm (σ) from its "
                                                f"plane, at most {s.max_plane_sigma_m * 1e3:g} mm: level the "
                                                f"soil")
    # in-plane axes: the nominal container x, laid into the plane
    nominal = cell.container.base_T_container.matrix()
    ex = nominal[:3, 0] - (nominal[:3, 0] @ n) * n
    ex /= np.linalg.norm(ex)
    ey = np.cross(n, ex)
    uv = np.stack([surface @ ex, surface @ ey], axis=1)
    (_, _), (_, _), angle = cv2.minAreaRect(uv.astype(np.float32))
    # minAreaRect's angle is one side's; the long side is x, the one closer to the nominal x
    best = None
    for a in np.radians([angle, angle + 90.0, angle + 180.0, angle + 270.0]):
        c, s_ = np.cos(a), np.sin(a)
        if best is None or c > best[1]:
            best = (a, c, s_)
    a, c, s_ = best
    x = c * ex + s_ * ey
    y = np.cross(n, x)
    u0, u1, v0, v1 = _edges(np.stack([surface @ x, surface @ y], axis=1))
    length, width = u1 - u0, v1 - v0
    size = cell.container.size
    if length < width:  # the nominal x fell on the short side: the cell's x is the long one
        raise CalibrationError("container_axes", f"the surface is {length * 1e3:.1f} mm along the nominal x "
                                                 f"and {width * 1e3:.1f} mm across: the nominal "
                                                 f"base_T_container is more than 45° off")
    for name, got, want in (("length", length, size[0]), ("width", width, size[1])):
        if abs(got - want) > s.max_size_error_m:
            raise CalibrationError("container_size", f"inner {name} measured {got * 1e3:.1f} mm, the cell "
                                                     f"says {want * 1e3:.1f} mm (tolerance "
                                                     f"{s.max_size_error_m * 1e3:g} mm)")
    n_floor, d_floor, rim_points, floor_from = _floor(pts, n, d, size[2], s)
    corner = u0 * x + v0 * y - d * n  # the surface plane's point at the rectangle's corner
    origin = corner - (n_floor @ corner + d_floor) * n_floor  # straight down onto the floor
    surface_height = float(n_floor @ corner + d_floor)
    z = n_floor
    x = x - (x @ z) * z
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, origin
    return ContainerResult(T, (float(length), float(width)), float(surface_height), rms, int(inliers.sum()),
                           rim_points, floor_from, surface)


def _floor(pts: np.ndarray, n: np.ndarray, d: float, wall_height_m: float, s: ContainerSettings):
    """The floor plane (n, d: n·p + d = 0), the rim's points and what it came from: the rim (the wall
    tops, ``wall_height_m`` over the floor; its normal is the container's z, steadier than a soil's)
    when it is seen, else the surface lowered by the settings' ``surface_height_m``."""
    height = pts @ n + d
    above = pts[height > 0.01]
    if len(above) >= MIN_RIM_POINTS:
        n_rim, d_rim, mask = _plane(above, PLANE_THRESHOLD_M, seed=1)
        tilt = float(np.degrees(np.arccos(min(1.0, abs(n_rim @ n)))))
        if mask.sum() >= MIN_RIM_POINTS and tilt <= s.max_rim_tilt_deg:
            rim = float(np.median(above[mask] @ n + d))
            return n_rim, d_rim + wall_height_m, int(mask.sum()), f"rim ({rim * 1e3:.1f} mm over the surface)"
    if s.surface_height_m is None:
        raise CalibrationError("floor", "no rim (wall tops) in view and no surface height given: give the "
                                        "soil's height over the floor (--surface-height, 0 for an empty "
                                        "container) or bring the wall tops into view")
    return n, d + s.surface_height_m, 0, "the given surface height"
