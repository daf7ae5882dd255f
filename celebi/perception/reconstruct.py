"""Particles from a height map: soil below a measured surface, so a simulation can start there.

The container floor is split into simulator cells of ``dx``; each holds ``particles_per_cell``
particles on a sub-lattice (``round(ppc^(1/3))`` per axis, as `celebi.sim` samples its soil
box), and a lattice site is kept when its centre lies below the surface height at its (x, y).
A seeded jitter of up to ±jitter·spacing/2 per axis breaks the lattice's symmetry; the kept set
is decided before the jitter so the jitter never changes the particle count.

Kept sites alone would leave each column's soil up to half a spacing off the surface (its top
is the last whole layer), so the columns are then fitted to the surface: each particle's height
above the floor is scaled by H(x, y) / ĥ(x, y), the wanted surface over the one its particles'
`SoilSurface` reads, a few times. The particles then give back the map they were made from
(measured on a smooth surface: 0.27 mm mean, 1.1 mm at the 99th percentile at 1 particle per
cell, 0.17 / 0.75 mm at 4; across a step sharper than the kernel, as close as the kernel
allows), which is what "the inverse of the height map" has to mean when every map is read with
the same definition. Before the fit the columns are 1.6–2.8 mm off on average.
"""

from __future__ import annotations

import numpy as np

from celebi.errors import ConfigError
from celebi.perception.grid import HeightMapGrid
from celebi.perception.surface import SoilSurface

#: passes of the column fit, and the over-relaxation of each pass's scale (measured on a smooth
#: surface at 1 and 4 particles per cell: 1.5 converges fastest, 2 starts to overshoot)
FIT_PASSES = 8
OVER_RELAXATION = 1.5


def lattice_below_surface(heights: np.ndarray, grid: HeightMapGrid, *, spacing: float, floor_m: float = 0.0
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Lattice sites (N, 3) of ``spacing`` below the surface ``heights``, and the lattice's steps (3,).

    In x and y the step is adjusted to fit the grid exactly (as the simulator fits its soil box);
    in z it is the nominal spacing."""
    counts = [max(1, int(round(e / spacing))) for e in grid.extent]
    steps = np.array([grid.extent[0] / counts[0], grid.extent[1] / counts[1], spacing])
    top = float(heights.max())
    n_z = max(0, int(np.ceil((top - floor_m) / spacing)))
    axes = [grid.origin[a] + (np.arange(counts[a]) + 0.5) * steps[a] for a in range(2)]
    axes.append(floor_m + (np.arange(n_z) + 0.5) * spacing)
    sites = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    ix, iy, inside = grid.cell_index(sites[:, :2])
    below = np.zeros(len(sites), dtype=bool)
    below[inside] = sites[inside, 2] < heights[ix[inside], iy[inside]]
    return sites[below], steps


def fit_columns_to_surface(x: np.ndarray, heights: np.ndarray, surface: SoilSurface,
                           passes: int = FIT_PASSES) -> np.ndarray:
    """``x`` with each particle's height above the floor scaled until ``surface`` reads ``heights``.

    A pass scales a column by at most 2 (or ½), and no particle is lifted above the map's highest
    surface: where the map holds a feature narrower than the kernel (a spike, a flying pixel) the
    fit would otherwise stretch its column without end, and soil above the surface is no soil."""
    grid, floor = surface.grid, surface.floor_m
    x = np.array(x, dtype=np.float64)
    wanted = grid.sample(heights, x[:, :2]) - floor
    top = float(np.max(heights))
    thin = 0.25 * surface.spacing_m   # columns this thin are left as they are: no soil to stretch
    for _ in range(passes):
        read = grid.sample(surface.heights(x), x[:, :2]) - floor
        scale = np.where((read > thin) & (wanted > thin), wanted / np.where(read > thin, read, 1.0), 1.0)
        scale = np.clip(scale ** OVER_RELAXATION, 0.5, 2.0)
        x[:, 2] = np.minimum(floor + (x[:, 2] - floor) * scale, top)
    return x


def particles_from_height_map(
    heights: np.ndarray,
    grid: HeightMapGrid,
    *,
    dx: float = 0.01,
    particles_per_cell: int = 4,
    jitter: float = 0.5,
    seed: int = 0,
    floor_m: float = 0.0,
) -> np.ndarray:
    """Positions (N, 3) of particles filling the space between ``floor_m`` and the surface
    ``heights``, fitted so that their `SoilSurface` reads ``heights`` back."""
    heights = grid.check(heights)
    if not np.all(np.isfinite(heights)):
        raise ConfigError("height map has NaN cells; fill them before reconstructing particles")
    if not (dx > 0 and particles_per_cell >= 1 and 0.0 <= jitter <= 1.0):
        raise ConfigError(
            f"need dx > 0, particles_per_cell >= 1 and jitter in [0, 1]; "
            f"got dx={dx}, particles_per_cell={particles_per_cell}, jitter={jitter}"
        )
    spacing = dx / particles_per_cell ** (1.0 / 3.0)
    sites, steps = lattice_below_surface(heights, grid, spacing=spacing, floor_m=floor_m)
    if len(sites) == 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    x = sites + rng.uniform(-0.5, 0.5, sites.shape) * jitter * steps[None, :]
    surface = SoilSurface(grid, spacing, particle_volume_m3=float(np.prod(steps)), floor_m=floor_m)
    return fit_columns_to_surface(x, heights, surface)


def reconstruct_fixed_count(heights: np.ndarray, grid: HeightMapGrid, scene, n: int, seed: int) -> np.ndarray:
    """``n`` particles of ``scene``'s sampling below the surface ``heights`` (a simulator's particle
    count is fixed: a new count recompiles its kernels).

    The scene's lattice reconstruction, made finer in steps of 1 % of the spacing until it holds at
    least ``n`` sites and then thinned at random to ``n`` (a lattice with a few per cent of its sites
    missing, not a random packing: a random subset of a much finer lattice compacts by millimetres
    when the simulator settles it), its columns fitted again so that the scene's surface (its
    particle volume) reads ``heights``."""
    heights = grid.check(heights)
    top, wall = float(np.max(heights)), float(scene.container.size[2])
    if top > wall - scene.lattice_spacing / 2:
        raise ConfigError(
            f"the measured surface reaches {top * 1e3:.1f} mm, within half a particle spacing of the "
            f"container's walls' top ({wall * 1e3:.0f} mm): no soil fits there (walls or the shovel read as "
            "soil? check the camera's calibration and that the tool is out of its view)")
    rng = np.random.default_rng(seed)
    surface = SoilSurface.of_scene(scene, grid)
    for shrink in np.linspace(1.0, 0.5, 51):
        x = particles_from_height_map(heights, grid, dx=scene.grid.dx * shrink,
                                      particles_per_cell=scene.soil.particles_per_cell,
                                      jitter=scene.soil.jitter, seed=seed)
        if len(x) >= n:
            kept = x[np.sort(rng.choice(len(x), n, replace=False))]
            return fit_columns_to_surface(kept, heights, surface)
    raise ConfigError(f"the measured surface holds fewer than {n} particle sites even at half the spacing")
