"""The soil surface from particles (`SoilSurface`): physical readings, the yardstick's noise against
the particle-tops estimator it replaced, narrow pits, and the hand-written gradient."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.errors import ConfigError
from celebi.perception import HeightMapGrid, SoilSurface, default_grid
from celebi.perception.definitions import YARDSTICK, flat_soil, measure, pit_soil, spacing_m
from celebi.perception.floor import mean_floor, pairwise_distance
from celebi.perception.particle_tops import ParticleTopsHeightMap

GRID = default_grid()  # 5 mm cells over the default 0.24 × 0.12 m container
DEPTH = 0.05  # the flat soil's top (`celebi.perception.definitions.DEPTH_M`)


def _soil(ppc: int, seed: int, jitter: float = 0.5, top: float = DEPTH):
    """The simulator's own sampling of a flat soil box (positions, volume per particle)."""
    return flat_soil(ppc, seed, jitter, top)


def _surface(ppc: int, volume: float) -> SoilSurface:
    return SoilSurface(GRID, spacing_m(ppc), particle_volume_m3=volume)


def _tops(ppc: int) -> ParticleTopsHeightMap:
    """The estimator the tasks used before: 8 mm footprint, τ = 1 mm, offset half a spacing."""
    return ParticleTopsHeightMap(GRID, footprint_m=0.008, tau_m=0.001, surface_offset_m=spacing_m(ppc) / 2)


@pytest.mark.parametrize("ppc", [1, 4, 8])
def test_an_unjittered_lattice_reads_its_own_top_everywhere_walls_included(ppc):
    x, volume = _soil(ppc, 0, jitter=0.0)
    h = _surface(ppc, volume).heights(x)
    # no offset to tune: the level set sits on the lattice's top face, by the walls as in the middle
    np.testing.assert_allclose(h, DEPTH, atol=2e-5)


@pytest.mark.parametrize("ppc", [1, 4, 8])
def test_a_jittered_flat_soil_reads_its_height_without_bias(ppc):
    maps = []
    for seed in range(3):
        x, volume = _soil(ppc, seed)
        maps.append(_surface(ppc, volume).heights(x))
    assert abs(np.mean(maps) - DEPTH) < 0.1e-3  # the tops estimator reads +0.5 to +1.2 mm here


@pytest.mark.parametrize("ppc", [1, 4, 8])
def test_two_samplings_of_a_flat_soil_are_closer_than_with_particle_tops(ppc):
    """The issue's bar: no further apart than with the estimator it replaced, at the loop's scale and
    above (measured: 1.11, 0.43, 0.27 mm against 1.49, 0.54, 0.36)."""
    surface, tops = [], []
    for seed in range(3):
        x, volume = _soil(ppc, seed)
        surface.append(_surface(ppc, volume).heights(x))
        tops.append(_tops(ppc).heights(x))
    assert pairwise_distance(surface) < 0.85 * pairwise_distance(tops)


@pytest.mark.parametrize("ppc", [1, 4, 8])
def test_a_pit_two_spacings_wide_reads_back_within_1mm_of_its_depth(ppc):
    """Without jitter, and as the mean of several samplings (one sampling adds its noise floor).
    At 8 particles per cell the pit is two 5 mm map cells wide, each touching a wall, so the map
    is read at 2.5 mm cells there: it is the surface that must keep the pit, not the map's grid."""
    grid = GRID if ppc < 8 else HeightMapGrid((0.0, 0.0), 0.0025, (96, 48))

    def pit_bottom(x, volume, cells):
        return SoilSurface(grid, spacing_m(ppc), particle_volume_m3=volume).heights(x)[cells]

    x, volume, bottom, cells = pit_soil(ppc, 0, jitter=0.0, grid=grid)
    assert abs(pit_bottom(x, volume, cells).min() - bottom) < 1e-3
    maps = []
    for seed in range(8):
        x, volume, _, _ = pit_soil(ppc, seed, grid=grid)
        maps.append(pit_bottom(x, volume, cells))
    assert abs(np.mean(maps, axis=0).min() - bottom) < 1e-3


def test_at_4_per_cell_the_yardstick_is_the_quietest_that_keeps_the_pit():
    """The trade-off the yardstick was chosen on (`celebi perception definitions`): every bare level set
    and the max of centres read a flat soil less steadily than the smoothed surface, and every definition
    that reads it more steadily (a larger relief) fills a pit two spacings wide in by more."""
    got = measure(4, samplings=3, pit_samplings=8)["definitions"]
    yardstick = got[YARDSTICK]
    assert abs(yardstick["pit_error_m"]) < 1e-3 and abs(yardstick["flat_bias_m"]) < 0.1e-3
    quieter = [label for label, d in got.items() if d["flat_noise_m"] < yardstick["flat_noise_m"]]
    assert quieter and all(label.startswith("surface, smoothed") for label in quieter), quieter
    for label in quieter:
        assert got[label]["pit_error_m"] > yardstick["pit_error_m"] + 0.1e-3, label


def _tilted_soil_with_a_pit(ppc: int, seed: int, tilt_rad: float):
    """A known shape built from particles: the simulator's sampling of a flat slab, turned by
    ``tilt_rad`` about the y axis (an inclined plane of uniform density), then a 20 mm square pit 25 mm
    deep taken out at x = 0.16 m; cropped to the container. Returns positions, volume, the plane's
    height at every cell centre and the cells inside the pit."""
    from celebi.sim.sampling import sample_box

    (length, width, _), s = container_m_and_depth(), spacing_m(ppc)
    x, volume = sample_box((-0.03, 0.0, -0.03), (length + 0.03, width, 0.05), s, 0.5, seed)
    pivot, (c, n) = np.array([length / 2, 0.0, 0.01]), (np.cos(tilt_rad), np.sin(tilt_rad))
    x = (x - pivot) @ np.array([[c, 0.0, -n], [0.0, 1.0, 0.0], [n, 0.0, c]]).T + pivot
    plane = lambda px: 0.01 + 0.04 / c + np.tan(tilt_rad) * (px - length / 2)   # noqa: E731
    pit = ((np.abs(x[:, 0] - 0.16) < 0.01) & (np.abs(x[:, 1] - width / 2) < 0.01)
           & (x[:, 2] > plane(0.16) - 0.025))
    keep = (x[:, 0] >= 0.0) & (x[:, 0] <= length) & (x[:, 2] >= 0.0) & ~pit
    xs, ys = GRID.cell_centres()
    inside = (np.abs(xs[:, None] - 0.16) < 0.006) & (np.abs(ys[None, :] - width / 2) < 0.006)
    return x[keep], volume, np.broadcast_to(plane(xs)[:, None], GRID.shape), inside


def container_m_and_depth():
    from celebi.perception.definitions import container_m

    return container_m()


def test_a_ramp_with_a_pit_reads_back_the_same_at_two_resolutions():
    """The same shape at 4 and 8 particles per cell, each the mean of four samplings: the plane within
    0.3 mm of its true height away from the pit, the two resolutions within 0.4 mm of each other there
    and within 1.5 mm inside the pit (measured: 0.21 / 0.16 mm, 0.27 mm, ≤ 0.95 mm)."""
    read = {}
    for ppc in (4, 8):
        maps = []
        for seed in range(4):
            x, volume, plane, inside = _tilted_soil_with_a_pit(ppc, seed, np.deg2rad(6.0))
            maps.append(_surface(ppc, volume).heights(x))
        read[ppc] = np.mean(maps, axis=0)
        xs, ys = GRID.cell_centres()
        away = ~((np.abs(xs[:, None] - 0.16) < 0.02) & (np.abs(ys[None, :] - 0.06) < 0.02))
        assert np.abs(read[ppc] - plane)[away].mean() < 0.3e-3, ppc
        assert np.all(read[ppc][inside] < plane[inside] - 0.02), "the pit is read"
    between = np.abs(read[4] - read[8])
    assert between[away].mean() < 0.4e-3 and between[inside].max() < 1.5e-3


def test_the_level_is_a_volume_fraction():
    for bad in (0.0, 1.0, float("nan")):
        with pytest.raises(ConfigError, match="SoilSurface.level must be a volume fraction in \\(0, 1\\)"):
            SoilSurface(GRID, 0.01, level=bad)


@pytest.mark.parametrize("ppc", [4, 8])
def test_particle_tops_fill_the_same_pit_in(ppc):
    """What the surface was chosen over: the tops estimator's footprint dilates the walls."""
    x, _, bottom, cells = pit_soil(ppc, 0, jitter=0.0)
    assert _tops(ppc).heights(x)[cells].min() - bottom > 10e-3


def test_cells_without_soil_read_the_floor_and_pass_no_gradient():
    grid = HeightMapGrid((0.0, 0.0), 0.01, (6, 3))
    x = np.array([[0.01, 0.01, 0.003]])                     # one particle: below half a volume fraction
    surface = SoilSurface(grid, 0.01)
    h, vjp = surface.heights_and_vjp(x)
    assert not surface.soil_cells(x).any() and np.all(h == 0.0)
    np.testing.assert_array_equal(vjp(np.ones(grid.shape)), 0.0)


@pytest.mark.parametrize("near_walls", [False, True])
def test_vjp_matches_central_differences(near_walls):
    rng = np.random.default_rng(7)
    grid = HeightMapGrid((0.0, 0.0), 0.005, (8, 6))
    lo = np.array([0.0, 0.0, 0.0]) if near_walls else np.array([0.01, 0.008, 0.004])
    hi = np.array([0.04, 0.03, 0.02]) if near_walls else np.array([0.03, 0.022, 0.02])
    x = lo + rng.uniform(size=(150, 3)) * (hi - lo)
    surface = SoilSurface(grid, 0.006)
    weights = rng.normal(size=grid.shape)
    h, vjp = surface.heights_and_vjp(x)
    grad = vjp(weights)
    eps, fd = 1e-7, np.zeros_like(x)
    for i in range(len(x)):
        for a in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, a] += eps
            xm[i, a] -= eps
            fd[i, a] = ((surface.heights(xp) - surface.heights(xm)) * weights).sum() / (2 * eps)
    assert np.abs(grad).max() > 0.5, "the gradient should not vanish on a covered surface"
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_mean_floor_of_independent_noise_matches_its_expectation():
    rng = np.random.default_rng(3)
    sigma, k = 1e-3, 8
    maps = 0.05 + rng.normal(0.0, sigma, (k, 40, 30))
    expected = 2 * sigma / np.sqrt(np.pi * k)             # E|mean_K − mean'_K| for normal noise
    assert mean_floor(maps) == pytest.approx(expected, rel=0.05)
    # and it is what two independent means of K maps really differ by
    other = 0.05 + rng.normal(0.0, sigma, (k, 40, 30))
    assert np.abs(maps.mean(0) - other.mean(0)).mean() == pytest.approx(expected, rel=0.05)


def test_bad_input_is_refused_with_the_field_named():
    with pytest.raises(ConfigError, match=r"\(N, 3\)"):
        SoilSurface(GRID, 0.006).heights(np.zeros((4, 2)))
    with pytest.raises(ConfigError, match="NaN"):
        SoilSurface(GRID, 0.006).heights(np.full((2, 3), np.nan))
    with pytest.raises(ConfigError, match="spacing_m"):
        SoilSurface(GRID, 0.0)
    with pytest.raises(ConfigError, match="kernel_spacings"):
        SoilSurface(GRID, 0.006, kernel_spacings=-1.0)
    with pytest.raises(ConfigError, match="bounds_m"):
        SoilSurface(GRID, 0.006, bounds_m=(0.1, 0.0, 0.0, 0.1))
    with pytest.raises(ConfigError, match="at least two"):
        mean_floor(np.zeros((1, 3, 3)))
