"""Excavation features Λe = (depth, start, length) of the largest hole (paper, §III-C).

Depth λd = reference − the lowest height inside the hole; start λs = x of its leading (smallest-x)
edge, the shovel travelling along +x; length λl = its extent along x. All in metres.

No hole: sizes (depth, length) are 0.0 — there is truly none of them — and the start, a
location, is NaN; ``found`` is False so a caller (the optimiser, ACE) handles the case
explicitly instead of reading a 0 as a position.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from celebi.features.masks import DEFAULT_FEATURES, FeatureConfig, hole_mask, regions
from celebi.perception.grid import HeightMapGrid


@dataclass(frozen=True)
class ExcavationFeatures:
    depth_m: float
    start_m: float
    length_m: float
    found: bool

    NAMES = ("depth_m", "start_m", "length_m")

    def as_array(self) -> np.ndarray:
        return np.array([self.depth_m, self.start_m, self.length_m])

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}


def excavation_features(heights: np.ndarray, grid: HeightMapGrid, reference_m: float,
                        config: FeatureConfig = DEFAULT_FEATURES) -> ExcavationFeatures:
    """Λe of the largest hole (by area; ties go to the one met first along +x)."""
    holes = regions(hole_mask(heights, reference_m, config), heights, grid, lowest=True, config=config)
    if not holes:
        return ExcavationFeatures(depth_m=0.0, start_m=math.nan, length_m=0.0, found=False)
    largest = max(holes, key=lambda r: (r.area_m2, -r.start_m))
    return ExcavationFeatures(
        depth_m=float(reference_m - largest.extreme_m),
        start_m=float(largest.start_m),
        length_m=float(largest.length_m),
        found=True,
    )
