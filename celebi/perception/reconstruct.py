"""Particles from a height map: soil below a measured surface, so a simulation can start there.

The container floor is split into simulator cells of ``dx``; each holds ``particles_per_cell``
particles on a sub-lattice (``round(ppc^(1/3))`` per axis, as `celebi.sim` samples its soil
box), and a lattice site is kept when its centre lies below the surface height at its (x, y).
The surface is read from the map's cell under the site (nearest cell). A seeded jitter of up
to ±jitter·spacing/2 per axis breaks the lattice's symmetry; the kept set is decided before
the jitter so the jitter never changes the particle count. The top particle of a column then
sits about half a spacing under the surface, which `ParticleHeightMap`'s default offset undoes.
"""

from __future__ import annotations

import numpy as np

from celebi.errors import ConfigError
from celebi.perception.grid import HeightMapGrid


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
    """Positions (N, 3) of particles filling the space between ``floor_m`` and the surface ``heights``."""
    heights = grid.check(heights)
    if not np.all(np.isfinite(heights)):
        raise ConfigError("height map has NaN cells; fill them before reconstructing particles")
    if not (dx > 0 and particles_per_cell >= 1 and 0.0 <= jitter <= 1.0):
        raise ConfigError(
            f"need dx > 0, particles_per_cell >= 1 and jitter in [0, 1]; "
            f"got dx={dx}, particles_per_cell={particles_per_cell}, jitter={jitter}"
        )
    spacing = dx / particles_per_cell ** (1.0 / 3.0)
    top = float(heights.max())
    if top <= floor_m:
        return np.zeros((0, 3))
    # x and y: the lattice step is adjusted to fit the grid exactly (as the simulator fits its
    # soil box); z: the nominal spacing, so every particle stands for a spacing³ volume.
    counts = [max(1, int(round(e / spacing))) for e in grid.extent]
    steps = np.array([grid.extent[0] / counts[0], grid.extent[1] / counts[1], spacing])
    n_z = int(np.ceil((top - floor_m) / spacing))
    axes = [grid.origin[a] + (np.arange(counts[a]) + 0.5) * steps[a] for a in range(2)]
    axes.append(floor_m + (np.arange(n_z) + 0.5) * spacing)
    sites = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    ix, iy, inside = grid.cell_index(sites[:, :2])
    below = np.zeros(len(sites), dtype=bool)
    below[inside] = sites[inside, 2] < heights[ix[inside], iy[inside]]
    sites = sites[below]
    rng = np.random.default_rng(seed)
    return sites + rng.uniform(-0.5, 0.5, sites.shape) * jitter * steps[None, :]
