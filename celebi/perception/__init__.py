"""Perception: height maps in the container frame, from particles and from point clouds."""

from celebi.perception.from_point_cloud import PointCloudHeightMap, height_map_from_points, remove_outliers
from celebi.perception.grid import DEFAULT_CELL_SIZE_M, HeightMapGrid, default_grid
from celebi.perception.loss import l1_loss
from celebi.perception.reconstruct import particles_from_height_map
from celebi.perception.surface import SoilSurface

__all__ = [
    "DEFAULT_CELL_SIZE_M", "HeightMapGrid", "PointCloudHeightMap", "SoilSurface", "default_grid",
    "height_map_from_points", "l1_loss", "particles_from_height_map", "remove_outliers",
]
