"""Edge-preserving smoothing of a height map: the sampling's noise averaged out, the soil's relief kept.

A surface read from particles carries the sampling's noise: on a flat soil, neighbouring cells
read heights a millimetre or so apart because the lattice's jitter put the top particles there,
not because the soil is rough. Averaging neighbours removes that noise but, done plainly, fills
pits and rounds edges: the dilation this yardstick exists to avoid. A bilateral filter averages a
cell with its neighbours weighted by distance **and** by how close their heights are,

    h'_i = Σ_j w_ij h_j / Σ_j w_ij,   w_ij = exp(−d_ij² / 2σ_s²) · exp(−(h_i − h_j)² / 2σ_r²),

so height differences well below ``relief_m`` (σ_r, the sampling's noise) are averaged over
``smoothing_m`` (σ_s), while a step well above it (a pit's wall, a trench's edge) gets no weight
across it and stays sharp. A linear slope reads back exactly (the weights are symmetric), by the
map's edges too: beyond them the map goes on as its point reflection about the edge cell (2 h_edge −
h_mirror), which continues a slope instead of folding it into a roof. The filter is smooth in the
heights, and `smooth_and_vjp` gives its exact vector–Jacobian product.
docs/skills.md says how ``smoothing_m`` and ``relief_m`` were chosen (`celebi perception definitions`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from celebi.errors import ConfigError

#: σ_s: the distance (m) the sampling's noise is averaged over (a Gaussian's standard deviation)
SMOOTHING_M = 0.008
#: σ_r: the height difference (m) below which neighbours count as the same soil, above it as relief
RELIEF_M = 0.001
#: the stencil reaches this many σ_s (the Gaussian's weight there is 4e-4)
STENCIL_SIGMAS = 2.5


@dataclass(frozen=True)
class EdgePreservingSmoothing:
    """The bilateral filter on a map of square cells of ``cell_m`` (module docstring).
    ``smoothing_m`` = 0 turns it off (the map passes through)."""

    cell_m: float
    smoothing_m: float = SMOOTHING_M
    relief_m: float = RELIEF_M

    def __post_init__(self) -> None:
        if not (np.isfinite(self.cell_m) and self.cell_m > 0):
            raise ConfigError(f"EdgePreservingSmoothing.cell_m must be > 0 m, got {self.cell_m}")
        if not (np.isfinite(self.smoothing_m) and 0.0 <= self.smoothing_m <= 0.05):
            raise ConfigError(f"smoothing_m must be in [0, 0.05] m (0: off), got {self.smoothing_m}")
        if not (np.isfinite(self.relief_m) and 0.0 < self.relief_m <= 0.05):
            raise ConfigError(f"relief_m must be in (0, 0.05] m, got {self.relief_m}")

    @property
    def radius(self) -> int:
        """The stencil's half width in cells."""
        return int(np.ceil(STENCIL_SIGMAS * self.smoothing_m / self.cell_m))

    def _offsets(self):
        r = self.radius
        for di in range(-r, r + 1):
            for dj in range(-r, r + 1):
                yield di, dj, float(np.exp(-((di * di + dj * dj) * self.cell_m ** 2)
                                           / (2.0 * self.smoothing_m ** 2)))

    def _neighbours(self, h: np.ndarray, padded: np.ndarray, di: int, dj: int) -> np.ndarray:
        r, (n0, n1) = self.radius, h.shape
        return padded[r + di:r + di + n0, r + dj:r + dj + n1]

    def _pad(self, a: np.ndarray) -> np.ndarray:
        r = self.radius
        if r >= min(a.shape):
            raise ConfigError(f"a {a.shape} map is too small for smoothing over {self.smoothing_m} m on "
                              f"{self.cell_m} m cells (the stencil reaches {r} cells)")
        return np.pad(a, r, mode="reflect", reflect_type="odd")

    def smooth(self, h: np.ndarray) -> np.ndarray:
        """The filtered map (same shape)."""
        return self.smooth_and_vjp(h, with_vjp=False)[0]

    def smooth_and_vjp(self, h: np.ndarray, with_vjp: bool = True
                       ) -> tuple[np.ndarray, Callable[[np.ndarray], np.ndarray] | None]:
        """The filtered map and a function mapping dL/dh' to dL/dh (both of ``h``'s shape)."""
        h = np.asarray(h, dtype=np.float64)
        if self.smoothing_m == 0.0 or self.radius == 0:
            return h.copy(), (lambda g: np.asarray(g, dtype=np.float64).copy()) if with_vjp else None
        padded, inv_r2 = self._pad(h), 1.0 / self.relief_m ** 2
        stencil = []
        num, den = np.zeros_like(h), np.zeros_like(h)
        for di, dj, spatial in self._offsets():
            nb = self._neighbours(h, padded, di, dj)
            w = spatial * np.exp(-0.5 * (nb - h) ** 2 * inv_r2)
            num += w * nb
            den += w
            stencil.append((di, dj, w))
        out = num / den
        if not with_vjp:
            return out, None

        def vjp(grad_out) -> np.ndarray:
            # out_i = Σ_j w_ij h_j / W_i with w_ij depending on h_i and h_j through (h_j − h_i):
            # ∂out_i/∂h_j = w_ij [1 − (h_j − h_i)(h_j − out_i)/σ_r²] / W_i for j's term, and the
            # same term's +w_ij (h_j − h_i)(h_j − out_i)/σ_r² / W_i on ∂out_i/∂h_i.
            g = np.asarray(grad_out, dtype=np.float64)
            if g.shape != h.shape:
                raise ConfigError(f"grad must have the map's shape {h.shape}, got {g.shape}")
            gw = g / den
            r, (n0, n1) = self.radius, h.shape
            to_neighbour = np.zeros((n0 + 2 * r, n1 + 2 * r))
            to_self = np.zeros_like(h)
            for di, dj, w in stencil:
                nb = self._neighbours(h, padded, di, dj)
                cross = w * (nb - h) * (nb - out) * inv_r2
                to_neighbour[r + di:r + di + n0, r + dj:r + dj + n1] += gw * (w - cross)
                to_self += gw * cross
            return to_self + _fold_reflected(to_neighbour, r)

        return out, vjp


def _fold_reflected(padded: np.ndarray, r: int) -> np.ndarray:
    """The adjoint of ``np.pad(a, r, mode="reflect", reflect_type="odd")``: a padded entry beyond the
    edge is 2 a[edge] − a[mirror], so its gradient goes twice to the edge and negated to the mirror."""
    a = padded.copy()
    for axis in (0, 1):
        a = np.moveaxis(a, axis, 0)
        n = a.shape[0] - 2 * r
        core = a[r:r + n].copy()
        for k in range(1, r + 1):
            low, high = a[r - k], a[r + n - 1 + k]   # padded[r − k] = 2 a[0] − a[k], and at the far edge
            core[0] += 2.0 * low
            core[k] -= low
            core[n - 1] += 2.0 * high
            core[n - 1 - k] -= high
        a = np.moveaxis(core, 0, axis)
    return a
