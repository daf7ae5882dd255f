"""Height maps from point clouds, reconstruction of particles below a surface, and the L1 loss."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.cell import load_cell
from celebi.errors import ConfigError
from celebi.perception import (
    HeightMapGrid,
    SoilSurface,
    default_grid,
    height_map_from_points,
    l1_loss,
    particles_from_height_map,
)
from celebi.perception.reconstruct import lattice_below_surface


def _surface_points(grid, height_fn, per_cell=20, seed=0):
    rng = np.random.default_rng(seed)
    n = grid.shape[0] * grid.shape[1] * per_cell
    xy = rng.uniform([0, 0], grid.extent, (n, 2)) + np.asarray(grid.origin)
    return np.column_stack([xy, height_fn(xy[:, 0], xy[:, 1])])


def test_points_in_the_camera_frame_are_mapped_by_the_cells_camera_pose():
    cell = load_cell()
    grid = default_grid()
    pts = _surface_points(grid, lambda x, y: 0.04 + 0.1 * x)
    c_T_cam = cell.container_T_camera()
    in_camera = c_T_cam.inverse().apply(pts)
    assert np.all(in_camera[:, 2] > 0.4), "the nominal camera looks down at the soil from above"
    hm = height_map_from_points(in_camera, grid, container_T_points=c_T_cam, percentile=100.0)
    direct = height_map_from_points(pts, grid, percentile=100.0)
    np.testing.assert_allclose(hm.heights, direct.heights, atol=1e-12)


def test_percentile_height_ignores_flying_pixels_and_crops():
    grid = default_grid()
    pts = _surface_points(grid, lambda x, y: 0.05 + 0.0 * x)
    spikes = pts[::50].copy()
    spikes[:, 2] = 0.5          # far above the z band: cropped
    outside = np.array([[0.5, 0.05, 0.05], [-0.1, 0.05, 0.05]])
    hm = height_map_from_points(np.vstack([pts, spikes, outside]), grid)
    np.testing.assert_allclose(hm.heights, 0.05)
    assert hm.filled_fraction == 0.0 and hm.counts.sum() == len(pts)


def test_percentile_is_robust_within_the_band():
    grid = HeightMapGrid((0.0, 0.0), 0.01, (2, 2))
    z = np.concatenate([np.full(19, 0.05), [0.09]])          # one flying pixel out of 20 per cell
    pts = np.column_stack([np.full(20, 0.005), np.full(20, 0.005), z])
    assert height_map_from_points(pts, grid, percentile=95).heights[0, 0] == pytest.approx(0.05)
    assert height_map_from_points(pts, grid, percentile=100).heights[0, 0] == pytest.approx(0.09)


def test_empty_cells_are_filled_from_the_nearest_and_reported():
    grid = HeightMapGrid((0.0, 0.0), 0.01, (10, 4))
    pts = _surface_points(grid, lambda x, y: np.where(x < 0.05, 0.04, 0.06), per_cell=10)
    hole = (pts[:, 0] > 0.07) & (pts[:, 0] < 0.09)       # cells ix = 7, 8 get no points (shadow)
    hm = height_map_from_points(pts[~hole], grid)
    assert hm.filled[7:9].all() and not hm.filled[:7].any() and not hm.filled[9:].any()
    assert hm.filled_fraction == pytest.approx(0.2)
    np.testing.assert_allclose(hm.heights[7:9], 0.06)
    with pytest.raises(ConfigError, match="no point"):
        height_map_from_points(np.array([[1.0, 1.0, 0.05]]), grid)


def test_outlier_removal_with_open3d():
    grid = HeightMapGrid((0.0, 0.0), 0.01, (6, 6))
    pts = _surface_points(grid, lambda x, y: 0.05 + 0.0 * x, per_cell=30)
    stray = np.array([[0.025, 0.025, 0.15]])
    hm = height_map_from_points(np.vstack([pts, stray]), grid, percentile=100, outlier_neighbors=20)
    np.testing.assert_allclose(hm.heights, 0.05)


@pytest.mark.parametrize("ppc", [1, 4])
def test_reconstruction_round_trips_through_the_soil_surface(ppc):
    """Particles made from a height map read that map back (the column fit), at the loop's
    resolution and the default scene's; volume within a layer of the map's."""
    grid = default_grid()
    xs, ys = grid.cell_centres()
    smooth = 0.045 + 0.005 * np.sin(xs[:, None] / 0.03) * np.cos(ys[None, :] / 0.04)
    x = particles_from_height_map(smooth, grid, dx=0.01, particles_per_cell=ppc, seed=0)
    spacing = 0.01 / ppc ** (1 / 3)
    _, steps = lattice_below_surface(smooth, grid, spacing=spacing)
    volume = float(np.prod(steps))
    assert abs(len(x) * volume - (smooth * grid.cell_size**2).sum()) < 0.5 * spacing * 0.24 * 0.12
    error = np.abs(SoilSurface(grid, spacing, particle_volume_m3=volume).heights(x) - smooth)
    # measured: mean 0.27 / 0.17 mm, 99th percentile 1.1 / 0.75 mm; the unfitted lattice: 1.6–2.8 mm
    assert error.mean() < 0.4e-3 and np.percentile(error, 99) < 1.5e-3


def test_reconstruction_of_a_spike_keeps_its_soil_below_the_surface():
    """A one-cell spike (a flying pixel the camera let through) cannot be fitted by a kernel a spacing
    wide; the fit must still leave every particle below the map's highest surface."""
    grid = default_grid()
    spiky = np.full(grid.shape, 0.05)
    spiky[20, 10] = 0.11
    x = particles_from_height_map(spiky, grid, dx=0.01, particles_per_cell=1, seed=0)
    assert x[:, 2].max() <= 0.11 and x[:, 2].min() > 0.0


def test_reconstruction_is_deterministic_and_jittered():
    grid = default_grid()
    flat = np.full(grid.shape, 0.03)
    a = particles_from_height_map(flat, grid, seed=1)
    b = particles_from_height_map(flat, grid, seed=1)
    c = particles_from_height_map(flat, grid, seed=2)
    np.testing.assert_array_equal(a, b)
    assert a.shape == c.shape and not np.allclose(a, c)
    with pytest.raises(ConfigError, match="NaN"):
        particles_from_height_map(np.full(grid.shape, np.nan), grid)


def test_l1_loss_value_and_gradient():
    rng = np.random.default_rng(0)
    h, t = rng.uniform(0, 0.1, (5, 4)), rng.uniform(0, 0.1, (5, 4))
    loss, grad = l1_loss(h, t)
    assert loss == pytest.approx(np.abs(h - t).mean())
    eps = 1e-7
    for idx in [(0, 0), (2, 3), (4, 1)]:
        hp, hm_ = h.copy(), h.copy()
        hp[idx] += eps
        hm_[idx] -= eps
        assert grad[idx] == pytest.approx((l1_loss(hp, t)[0] - l1_loss(hm_, t)[0]) / (2 * eps), rel=1e-6)
    mask = np.zeros((5, 4), bool)
    mask[0] = True
    assert l1_loss(h, t, mask)[0] == pytest.approx(np.abs(h[0] - t[0]).mean())
    with pytest.raises(ConfigError, match="does not match"):
        l1_loss(h, t[:4])


def test_points_on_the_walls_inner_faces_and_tops_are_not_soil():
    """A camera sees the container's inner wall faces: kept, an edge cell's percentile reads the wall."""
    from celebi.perception.from_point_cloud import inside_container

    grid = HeightMapGrid((0.0, 0.0), 0.01, (24, 12))
    rng = np.random.default_rng(0)
    soil = np.column_stack([rng.uniform(0, 0.24, 20000), rng.uniform(0, 0.12, 20000), np.full(20000, 0.05)])
    z = rng.uniform(0.05, 0.12, 2000)
    wall = np.column_stack([np.full(2000, 0.0005), rng.uniform(0, 0.12, 2000), z])  # the back wall's face
    rim = np.column_stack([np.full(500, -0.004), rng.uniform(0, 0.12, 500), np.full(500, 0.12)])
    cloud = np.concatenate([soil, wall, rim])
    raw = height_map_from_points(cloud, grid).heights
    assert raw[0].max() > 0.1  # the wall's face read as soil by the edge cells
    kept = inside_container(cloud, (0.24, 0.12, 0.12), 0.002)
    np.testing.assert_allclose(height_map_from_points(kept, grid).heights, 0.05)
    with pytest.raises(ConfigError, match="margin_m"):
        inside_container(cloud, (0.24, 0.12, 0.12), 0.1)


def test_a_surface_up_to_the_walls_top_is_refused_naming_its_height():
    from celebi.perception.reconstruct import reconstruct_fixed_count
    from celebi.sim import load_scene

    scene = load_scene()
    grid = HeightMapGrid((0.0, 0.0), 0.005, (48, 24))
    heights = np.full(grid.shape, 0.05)
    heights[0] = 0.1199  # an edge row reading the wall's top
    with pytest.raises(ConfigError, match=r"reaches 119.9 mm.*walls' top \(120 mm\)"):
        reconstruct_fixed_count(heights, grid, scene, 1000, 0)
