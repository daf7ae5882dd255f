"""Levelling features Λl = (hole area, hole start, peak start, peak end) (paper, §III-C).

"First" means the first region met along +x. The reference level for levelling is the mean
soil height (`mean_level`): the height a flat surface holding the same soil would have.

No hole: area 0.0 (truly no hole area, which is what the "No Holes" phase tests) and start NaN;
no peak: start and end NaN. ``hole_found`` / ``peak_found`` say which case applies.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from celebi.features.masks import DEFAULT_FEATURES, FeatureConfig, hole_mask, peak_mask, regions
from celebi.perception.grid import HeightMapGrid


@dataclass(frozen=True)
class LevellingFeatures:
    hole_area_m2: float
    hole_start_m: float
    peak_start_m: float
    peak_end_m: float
    hole_found: bool
    peak_found: bool

    NAMES = ("hole_area_m2", "hole_start_m", "peak_start_m", "peak_end_m")

    def as_array(self) -> np.ndarray:
        return np.array([self.hole_area_m2, self.hole_start_m, self.peak_start_m, self.peak_end_m])

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}


def mean_level(heights: np.ndarray) -> float:
    """Mean height (m): the level of a flat surface with the same volume of soil."""
    return float(np.mean(heights))


def levelling_features(heights: np.ndarray, grid: HeightMapGrid, reference_m: float | None = None,
                       config: FeatureConfig = DEFAULT_FEATURES) -> LevellingFeatures:
    """Λl against ``reference_m`` (default: the map's own `mean_level`)."""
    heights = grid.check(heights)
    ref = mean_level(heights) if reference_m is None else reference_m
    holes = regions(hole_mask(heights, ref, config), heights, grid, lowest=True, config=config)
    peaks = regions(peak_mask(heights, ref, config), heights, grid, lowest=False, config=config)
    hole, peak = (holes[0] if holes else None), (peaks[0] if peaks else None)
    return LevellingFeatures(
        hole_area_m2=hole.area_m2 if hole else 0.0,
        hole_start_m=hole.start_m if hole else math.nan,
        peak_start_m=peak.start_m if peak else math.nan,
        peak_end_m=peak.end_m if peak else math.nan,
        hole_found=hole is not None,
        peak_found=peak is not None,
    )
