"""Features: hole and peak maps of a height map, and the excavation and levelling feature sets."""

from celebi.features.excavation import ExcavationFeatures, excavation_features
from celebi.features.levelling import LevellingFeatures, levelling_features, mean_level
from celebi.features.masks import FeatureConfig, Region, hole_mask, peak_mask, regions

__all__ = [
    "ExcavationFeatures", "FeatureConfig", "LevellingFeatures", "Region", "excavation_features",
    "hole_mask", "levelling_features", "mean_level", "peak_mask", "regions",
]
