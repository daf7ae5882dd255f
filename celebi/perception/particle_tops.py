"""The particle-tops height map: the estimator Celebi used before `SoilSurface`, kept as the
yardstick's reference (`celebi perception bench` and the tests measure the surface against it).

Each particle covers a square footprint of half-width ``footprint_m`` around its (x, y) with a
separable tent weight w_ic = (1 − |Δx|/ρ)₊ (1 − |Δy|/ρ)₊ to cell centre c. A cell's height is the
softmax-weighted mean of the heights of the particles covering it,

    h_c = Σ_i s_ic z_i + offset,   s_ic = w_ic exp(z_i / τ) / Σ_j w_jc exp(z_j / τ),

so for τ → 0 it is the height of the highest particle centre in the footprint plus ``offset``.
Its flat-lattice noise is low (the highest of several uniformly jittered centres varies little),
but it is a dilation: every cell reads the highest particle within ρ, so a pit narrower than
about 2ρ + a spacing reads shallow (18–20 mm of a 20 mm pit two spacings wide at 4 and 8 particles
per cell), and the offset that turns centres into a surface depends on the jitter. Not used for
any loss, prediction or rendering.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from celebi.errors import ConfigError
from celebi.perception.grid import HeightMapGrid


@dataclass(frozen=True)
class ParticleTopsHeightMap:
    """Height map of the highest particle centres on ``grid`` (the reference estimator).

    ``footprint_m`` (ρ): half-width of a particle's footprint; it must exceed half the particle
    spacing so every cell under the soil is covered. ``tau_m`` (τ): softness of the max; a
    fraction of the particle spacing keeps lower layers out (weight e^{-spacing/τ}).
    ``surface_offset_m``: added to every covered cell. ``empty_height_m``: height of a cell no
    particle covers.
    """

    grid: HeightMapGrid
    footprint_m: float = 0.008
    tau_m: float = 0.001
    surface_offset_m: float = 0.003125
    empty_height_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("footprint_m", "tau_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"ParticleTopsHeightMap.{name} must be a finite value > 0, got {value}")
        for name in ("surface_offset_m", "empty_height_m"):
            if not np.isfinite(getattr(self, name)):
                raise ConfigError(f"ParticleTopsHeightMap.{name} must be finite, got {getattr(self, name)}")

    def heights(self, x) -> np.ndarray:
        """Height (m) per cell, shape ``grid.shape``, for particles ``x`` (N, 3)."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3 or not np.all(np.isfinite(x)):
            raise ConfigError(f"particle positions must be finite with shape (N, 3), got {x.shape}")
        g, rho = self.grid, self.footprint_m
        rows, cell, d = g.cells_near(x[:, :2], rho)
        z, w = x[rows, 2], (1.0 - np.abs(d[:, 0]) / rho) * (1.0 - np.abs(d[:, 1]) / rho)
        n_cells = g.shape[0] * g.shape[1]
        z_max = np.full(n_cells, -np.inf)
        np.maximum.at(z_max, cell, z)
        e = w * np.exp((z - z_max[cell]) / self.tau_m)          # ≤ 1, stable
        total = np.bincount(cell, weights=e, minlength=n_cells)
        covered = total > 0
        mean = np.bincount(cell, weights=e * z, minlength=n_cells) / np.where(covered, total, 1.0)
        return np.where(covered, mean + self.surface_offset_m, self.empty_height_m).reshape(g.shape)
