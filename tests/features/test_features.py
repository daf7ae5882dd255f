"""Hole/peak maps and the excavation and levelling features on synthetic height maps with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from celebi.features import (
    FeatureConfig,
    excavation_features,
    hole_mask,
    levelling_features,
    mean_level,
    peak_mask,
)
from celebi.perception import default_grid

GRID = default_grid()          # 5 mm cells, 48 × 24, origin at the floor corner
C = GRID.cell_size


def _flat(level=0.05):
    return np.full(GRID.shape, level)


def test_opening_removes_specks_and_closing_bridges_gaps():
    h = _flat()
    h[30, 10] = 0.03                     # a one-cell speck: not a hole
    h[5:15, 5:15] = 0.03                 # a hole with a one-cell ridge through it
    h[10, 5:15] = 0.05
    m = hole_mask(h, 0.05)
    assert not m[30, 10]
    assert m[5:15, 5:15].all() and m.sum() == 100


def test_masks_keep_regions_touching_the_wall():
    h = _flat()
    h[0:6, 0:8] = 0.03
    np.testing.assert_array_equal(hole_mask(h, 0.05)[0:6, 0:8], True)
    assert hole_mask(h, 0.05).sum() == 48


def test_excavation_features_of_the_largest_hole():
    h = _flat()
    h[10:20, 5:15] = 0.03          # 10 × 10 cells: x ∈ [0.05, 0.10)
    h[14, 9] = 0.022               # its deepest cell
    h[30:34, 5:9] = 0.01           # a smaller, deeper hole: not the largest
    f = excavation_features(h, GRID, reference_m=0.05)
    assert f.found
    assert f.depth_m == pytest.approx(0.028)
    assert f.start_m == pytest.approx(10 * C)
    assert f.length_m == pytest.approx(10 * C)


def test_shallow_dents_below_threshold_are_no_hole():
    h = _flat()
    h[10:20, 5:15] = 0.047         # 3 mm: under the 5 mm threshold
    f = excavation_features(h, GRID, reference_m=0.05)
    assert not f.found and f.depth_m == 0.0 and f.length_m == 0.0 and math.isnan(f.start_m)
    assert f.to_dict()["start_m"] is None
    g = excavation_features(h, GRID, reference_m=0.05, config=FeatureConfig(threshold_m=0.002))
    assert g.found and g.depth_m == pytest.approx(0.003)


def test_levelling_features_of_the_first_hole_and_peak():
    h = _flat(0.05)
    h[8:14, 4:10] = 0.03           # hole: 6 × 6 cells from x = 0.04
    h[30:34, 4:10] = 0.03          # a second, later hole: ignored
    h[20:26, 10:20] = 0.07         # peak: x ∈ [0.10, 0.13)
    h[40:44, 2:6] = 0.08           # a later peak: ignored
    f = levelling_features(h, GRID, reference_m=0.05)
    assert f.hole_found and f.peak_found
    assert f.hole_area_m2 == pytest.approx(36 * C * C)
    assert f.hole_start_m == pytest.approx(8 * C)
    assert f.peak_start_m == pytest.approx(20 * C)
    assert f.peak_end_m == pytest.approx(26 * C)


def test_levelling_reference_defaults_to_the_mean_level():
    h = _flat(0.05)
    h[8:14, 4:10] = 0.03
    h[20:26, 4:10] = 0.07          # same volume as the hole: the mean stays 0.05
    assert mean_level(h) == pytest.approx(0.05)
    f = levelling_features(h, GRID)
    assert f.hole_start_m == pytest.approx(8 * C) and f.peak_start_m == pytest.approx(20 * C)


def test_flat_surface_has_no_hole_and_no_peak():
    f = levelling_features(_flat(0.05), GRID)
    assert not f.hole_found and not f.peak_found and f.hole_area_m2 == 0.0
    assert all(math.isnan(v) for v in (f.hole_start_m, f.peak_start_m, f.peak_end_m))
    assert peak_mask(_flat(0.05), 0.05).sum() == 0
