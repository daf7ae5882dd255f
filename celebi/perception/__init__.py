"""Perception: height maps in the container frame, from particles and from point clouds."""

from celebi.perception.grid import HeightMapGrid

__all__ = ["HeightMapGrid"]
