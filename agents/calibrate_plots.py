"""The calibration reports' figures: per-view residuals, a view's detections, the plane fit."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _figure(path: Path, draw, size=(7.0, 4.0)) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=size)
    try:
        draw(fig, ax)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return path


def plot_view_residuals(path: Path, result) -> Path:
    """Bars: each view's reprojection RMS through the calibrated chain; dropped views in red."""

    def draw(fig, ax):
        names = [v.name for v in result.views]
        rms = [0.0 if np.isnan(v.rms_px) else v.rms_px for v in result.views]
        colours = ["tab:red" if v.rejected else "tab:blue" for v in result.views]
        ax.bar(range(len(names)), rms, color=colours)
        ax.set_xticks(range(len(names)), names, rotation=60, fontsize=7)
        ax.set_ylabel("reprojection RMS (px)")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_title(f"hand-eye: {result.method}, {result.rms_px:.3f} px RMS (red: dropped)", fontsize=9)

    return _figure(path, draw)


def plot_detection(path: Path, name: str, pixels: np.ndarray, det) -> Path:
    """One view's image with its detected ChArUco corners and their ids."""

    def draw(fig, ax):
        ax.imshow(pixels, cmap="gray", vmin=0, vmax=255)
        ax.scatter(det.corners_px[:, 0], det.corners_px[:, 1], s=30, facecolors="none", edgecolors="lime")
        for (u, v), i in zip(det.corners_px, det.ids, strict=True):
            ax.annotate(str(i), (u, v), color="yellow", fontsize=6, xytext=(3, 3), textcoords="offset points")
        ax.set_title(f"{name}: {len(det)} corners, {det.markers} markers", fontsize=9)
        ax.axis("off")

    return _figure(path, draw, size=(8.0, 4.8))


def plot_plane_fit(path: Path, result, cell) -> Path:
    """The surface's inliers in the measured container frame, coloured by their distance to the plane,
    with the cell's inner rectangle."""

    def draw(fig, ax):
        T = np.linalg.inv(result.base_T_container)
        p = result.inlier_points @ T[:3, :3].T + T[:3, 3]
        dz = (p[:, 2] - result.surface_height_m) * 1e3
        sc = ax.scatter(p[:, 0], p[:, 1], c=dz, s=1, cmap="coolwarm", vmin=-2, vmax=2)
        L, W = cell.container.size[:2]
        ax.plot([0, L, L, 0, 0], [0, 0, W, W, 0], "k-", lw=1)
        ax.set_aspect("equal")
        ax.set_xlabel("container x (m)")
        ax.set_ylabel("container y (m)")
        fig.colorbar(sc, ax=ax, label="distance to the plane (mm)")
        ax.set_title(f"plane fit: σ {result.plane_sigma_m * 1e3:.2f} mm, inner "
                     f"{result.size_m[0] * 1e3:.1f} × {result.size_m[1] * 1e3:.1f} mm", fontsize=9)

    return _figure(path, draw)
