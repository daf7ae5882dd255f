"""Height map from particles: surface values and the hand-written gradient against finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.errors import ConfigError
from celebi.perception import HeightMapGrid, ParticleHeightMap, default_grid


def _lattice(top: float, spacing: float, extent=(0.24, 0.12)) -> np.ndarray:
    axes = [(np.arange(int(round(e / spacing))) + 0.5) * spacing for e in extent]
    axes.append((np.arange(int(round(top / spacing))) + 0.5) * spacing)
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def test_default_grid_has_5mm_cells_over_the_container():
    g = default_grid()
    assert g.shape == (48, 24) and g.cell_size == 0.005


def test_flat_lattice_gives_its_surface_height():
    spacing = 0.006
    x = _lattice(0.048, spacing)
    h = ParticleHeightMap(default_grid(), surface_offset_m=spacing / 2).heights(x)
    # the layer below weighs e^{-spacing/τ} ≈ 0.25 %, i.e. ≤ 0.02 mm
    np.testing.assert_allclose(h, 0.048, atol=2e-5)


def test_step_surface_is_located_to_within_a_footprint():
    spacing = 0.004
    x = _lattice(0.048, spacing)
    x = x[~((x[:, 0] > 0.1) & (x[:, 2] > 0.028))]   # a 2 cm deep pit for x > 0.1 m
    hm = ParticleHeightMap(default_grid(), footprint_m=0.005, surface_offset_m=spacing / 2)
    h = hm.heights(x)
    xs, _ = hm.grid.cell_centres()
    np.testing.assert_allclose(h[xs < 0.095], 0.048, atol=1e-4)
    np.testing.assert_allclose(h[xs > 0.105], 0.028, atol=1e-4)


def test_uncovered_cells_are_the_floor_and_pass_no_gradient():
    grid = HeightMapGrid((0.0, 0.0), 0.01, (6, 3))
    x = np.array([[0.01, 0.01, 0.03]])
    hm = ParticleHeightMap(grid, footprint_m=0.012, surface_offset_m=0.0)
    h, vjp = hm.heights_and_vjp(x)
    covered = hm.coverage(x)
    assert covered.sum() == 4 and covered[:2, :2].all()
    np.testing.assert_allclose(h[covered], 0.03)
    assert np.all(h[~covered] == 0.0)
    g = np.zeros(grid.shape)
    g[~covered] = 1.0
    np.testing.assert_array_equal(vjp(g), 0.0)


@pytest.mark.parametrize("tau", [0.001, 0.004])
def test_vjp_matches_finite_differences(tau):
    rng = np.random.default_rng(7)
    grid = HeightMapGrid((0.0, 0.0), 0.005, (8, 6))
    x = np.column_stack([rng.uniform(0, 0.04, 120), rng.uniform(0, 0.03, 120), rng.uniform(0.01, 0.03, 120)])
    hm = ParticleHeightMap(grid, footprint_m=0.008, tau_m=tau)
    weights = rng.normal(size=grid.shape)
    h, vjp = hm.heights_and_vjp(x)
    grad = vjp(weights)
    eps = 1e-8
    fd = np.zeros_like(x)
    for i in range(x.shape[0]):
        for a in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, a] += eps
            xm[i, a] -= eps
            fd[i, a] = ((hm.heights(xp) - hm.heights(xm)) * weights).sum() / (2 * eps)
    assert np.abs(grad).max() > 1.0, "gradient should not vanish on a covered surface"
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


def test_only_top_particles_receive_height_gradient():
    spacing = 0.006
    x = _lattice(0.048, spacing)
    hm = ParticleHeightMap(default_grid(), surface_offset_m=spacing / 2)
    _, vjp = hm.heights_and_vjp(x)
    g = vjp(np.ones(hm.grid.shape) / hm.grid.shape[0] / hm.grid.shape[1])
    top = np.isclose(x[:, 2], x[:, 2].max())
    assert g[top, 2].min() > 0
    assert np.abs(g[x[:, 2] < 0.03, 2]).max() < 1e-6 * g[top, 2].min()


def test_bad_input_is_rejected():
    with pytest.raises(ConfigError, match="shape"):
        ParticleHeightMap(default_grid()).heights(np.zeros((4, 2)))
    with pytest.raises(ConfigError, match="NaN"):
        ParticleHeightMap(default_grid()).heights(np.full((2, 3), np.nan))
    with pytest.raises(ConfigError, match="tau_m"):
        ParticleHeightMap(default_grid(), tau_m=0.0)
