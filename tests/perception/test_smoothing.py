"""The edge-preserving smoothing of height maps (`celebi.perception.smoothing`): noise averaged,
relief kept, linear slopes exact, and the hand-written VJP against central differences."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.errors import ConfigError
from celebi.perception.smoothing import EdgePreservingSmoothing

CELL = 0.005


def _noisy_map_with_a_pit(rng: np.random.Generator) -> np.ndarray:
    h = 0.05 + 0.0005 * rng.standard_normal((20, 12))
    h[8:11, 4:7] -= 0.02
    return h


def test_vjp_matches_central_differences_across_noise_and_a_pit():
    rng = np.random.default_rng(0)
    h, weights = _noisy_map_with_a_pit(rng), rng.standard_normal((20, 12))
    smoothing = EdgePreservingSmoothing(CELL)
    _, vjp = smoothing.smooth_and_vjp(h)
    eps, fd = 1e-7, np.zeros_like(h)
    for idx in np.ndindex(h.shape):
        hp, hm = h.copy(), h.copy()
        hp[idx] += eps
        hm[idx] -= eps
        fd[idx] = ((smoothing.smooth(hp) - smoothing.smooth(hm)) * weights).sum() / (2 * eps)
    np.testing.assert_allclose(vjp(weights), fd, rtol=1e-6, atol=1e-8 * np.abs(fd).max())


def test_noise_is_averaged_and_a_step_well_above_the_relief_is_kept():
    rng = np.random.default_rng(1)
    noise = 0.0003 * rng.standard_normal((48, 24))
    out = EdgePreservingSmoothing(CELL).smooth(0.05 + noise)
    assert np.std(out - 0.05) < np.std(noise) / 3      # σ_s = 8 mm on 5 mm cells: ~8 cells averaged
    step = np.where(np.arange(48)[:, None] < 24, 0.03, 0.05) * np.ones((48, 24))
    np.testing.assert_allclose(EdgePreservingSmoothing(CELL).smooth(step), step, atol=1e-12)


def test_a_linear_slope_reads_back_exactly_walls_included():
    xs, ys = np.meshgrid(np.arange(48) * CELL, np.arange(24) * CELL, indexing="ij")
    ramp = 0.02 + 0.1 * xs + 0.05 * ys                   # 0.5 mm per cell along x
    out = EdgePreservingSmoothing(CELL).smooth(ramp)
    np.testing.assert_allclose(out, ramp, atol=1e-12)   # the map goes on beyond its edges as a slope


def test_off_passes_the_map_and_its_gradient_through():
    h = np.random.default_rng(2).standard_normal((6, 5))
    out, vjp = EdgePreservingSmoothing(CELL, smoothing_m=0.0).smooth_and_vjp(h)
    np.testing.assert_array_equal(out, h)
    np.testing.assert_array_equal(vjp(h), h)


def test_bad_settings_are_refused_with_the_field_and_range_named():
    with pytest.raises(ConfigError, match=r"smoothing_m must be in \[0, 0.05\]"):
        EdgePreservingSmoothing(CELL, smoothing_m=-0.001)
    with pytest.raises(ConfigError, match=r"relief_m must be in \(0, 0.05\]"):
        EdgePreservingSmoothing(CELL, relief_m=0.0)
    with pytest.raises(ConfigError, match="too small"):
        EdgePreservingSmoothing(CELL).smooth(np.zeros((3, 3)))
    with pytest.raises(ConfigError, match="grad must have the map's shape"):
        EdgePreservingSmoothing(CELL).smooth_and_vjp(np.zeros((10, 10)))[1](np.zeros((4, 4)))
