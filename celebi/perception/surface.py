"""The soil's surface from simulated particles: the level set of the continuum they stand for.

A particle of an MPM soil is a sample of a continuum: it carries a volume ``V`` (its share of
the soil, spacing³ for the sampled lattice), not a grain at its centre. Spread with the
quadratic B-spline kernel of width ``h`` (MPM's own interpolation kernel), the particles give a
volume-fraction field

    φ(p) = Σ_i V · B((p − x_i)/h) / h³,   B(u) = b(u_x) b(u_y) b(u_z),

which is ≈ 1 inside the soil and 0 in the air. The **surface is where φ falls to one half**, and
a cell's height is the highest such point above its centre. With ``h`` = the particle spacing the
kernel is a partition of unity on the lattice and, by the lattice's mirror symmetry about its
top face, a flat lattice reads exactly its own top (no offset to tune, whatever the jitter's
statistics), while the kernel reaches no further than 1.5 spacings, so a pit two spacings wide
keeps its depth. Where soil meets a container wall or the floor the continuum goes on in its
mirror image (ghost particles), so cells by a wall read like cells in the middle.

Heights are the exact roots of φ = ½ along each cell's vertical (a march down from above the
highest particle, then safeguarded Newton), so the hand-written vector–Jacobian product is
exact: by the implicit-function theorem ∂h/∂θ = −(∂φ/∂θ)/(∂φ/∂z) at the root. A cell no soil
reaches reads the floor and passes no gradient.

One sampling of a coarse soil still reads a millimetre of noise from cell to cell (where the
lattice's jitter put the top particles), so the level set's heights are then filtered by
`EdgePreservingSmoothing`: neighbours whose heights differ by less than ``relief_m`` (the noise)
are averaged over ``smoothing_m``, a step well above it (a pit's wall) is kept sharp. Its VJP is
exact too and composes with the root's. docs/skills.md says why this definition and what it
measured against the particle-tops estimator it replaced.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from celebi.errors import ConfigError
from celebi.perception.grid import HeightMapGrid
from celebi.perception.smoothing import RELIEF_M, SMOOTHING_M, EdgePreservingSmoothing

#: the kernel's reach in units of its width: the quadratic B-spline is zero beyond |u| = 1.5
KERNEL_REACH = 1.5
#: Newton iterations after the march (converged to < 1e-12 m in practice)
NEWTON_ITERATIONS = 8


def bspline2(u: np.ndarray) -> np.ndarray:
    """The quadratic B-spline b(u) (support |u| < 1.5, ∫ b = 1, b(0) = ¾)."""
    a = np.abs(u)
    return np.where(a < 0.5, 0.75 - a * a, np.where(a < 1.5, 0.5 * (1.5 - a) ** 2, 0.0))


def bspline2_derivative(u: np.ndarray) -> np.ndarray:
    """b′(u)."""
    a = np.abs(u)
    return np.where(a < 0.5, -2.0 * u, np.where(a < 1.5, -np.sign(u) * (1.5 - a), 0.0))


@dataclass(frozen=True)
class _Pairs:
    """(particle, cell) pairs within the kernel's lateral reach, and what the root needs of them."""

    source: np.ndarray   # row of the real particle a (maybe ghost) particle stands for
    flip: np.ndarray     # (P, 3): ±1, how the ghost's coordinate follows the real one
    cell: np.ndarray     # flat cell index
    a: np.ndarray        # V · b(dx/h) b(dy/h) / h³
    da_dx: np.ndarray
    da_dy: np.ndarray
    z: np.ndarray        # the (ghost) particle's height


@dataclass(frozen=True)
class SoilSurface:
    """Heights on ``grid`` of the soil that particles of spacing ``spacing_m`` stand for.

    ``kernel_spacings``: the kernel width ``h`` in particle spacings (1: the lattice's own
    partition of unity; wider is smoother but fills narrow pits). ``level``: the volume fraction
    the surface is read at (½: a flat lattice reads its own top; other levels read above or below
    it — kept for the study of definitions, `celebi.perception.definitions`). ``particle_volume_m3``: the
    volume each particle stands for (default spacing³). ``bounds_m``: the container's walls
    ``(x_min, x_max, y_min, y_max)`` the soil is mirrored at (default: the grid's rectangle);
    ``floor_m``: the floor it is mirrored at, and what a cell without soil reads.
    ``smoothing_m``, ``relief_m``: the edge-preserving smoothing of the level set's heights
    (`EdgePreservingSmoothing`; ``smoothing_m`` = 0: the bare level set).
    """

    grid: HeightMapGrid
    spacing_m: float
    kernel_spacings: float = 1.0
    particle_volume_m3: float | None = None
    bounds_m: tuple[float, float, float, float] | None = None
    floor_m: float = 0.0
    level: float = 0.5
    smoothing_m: float = SMOOTHING_M
    relief_m: float = RELIEF_M

    def __post_init__(self) -> None:
        if not (np.isfinite(self.level) and 0.0 < self.level < 1.0):
            raise ConfigError(f"SoilSurface.level must be a volume fraction in (0, 1), got {self.level}")
        for name in ("spacing_m", "kernel_spacings"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"SoilSurface.{name} must be a finite value > 0, got {value}")
        if self.particle_volume_m3 is not None and not (
                np.isfinite(self.particle_volume_m3) and self.particle_volume_m3 > 0):
            raise ConfigError(f"SoilSurface.particle_volume_m3 must be > 0, got {self.particle_volume_m3}")
        if not np.isfinite(self.floor_m):
            raise ConfigError(f"SoilSurface.floor_m must be finite, got {self.floor_m}")
        if self.bounds_m is None:
            (x0, y0), (ex, ey) = self.grid.origin, self.grid.extent
            object.__setattr__(self, "bounds_m", (x0, x0 + ex, y0, y0 + ey))
        b = tuple(float(v) for v in self.bounds_m)
        if len(b) != 4 or not all(np.isfinite(b)) or b[0] >= b[1] or b[2] >= b[3]:
            raise ConfigError(f"SoilSurface.bounds_m must be (x_min, x_max, y_min, y_max) with min < max, "
                              f"got {self.bounds_m}")
        object.__setattr__(self, "bounds_m", b)
        object.__setattr__(self, "_smoothing", EdgePreservingSmoothing(self.grid.cell_size, self.smoothing_m,
                                                                       self.relief_m))

    @classmethod
    def of_scene(cls, scene, grid: HeightMapGrid | None = None, **settings) -> SoilSurface:
        """The surface of a simulator scene's soil (its lattice spacing and particle volume, mirrored at
        its container's walls) on ``grid`` (default: the 5 mm grid over its container); ``settings``:
        the other fields (``kernel_spacings``, ``smoothing_m``, ...)."""
        from celebi.perception.grid import default_grid

        size = scene.container.size
        return cls(grid if grid is not None else default_grid(tuple(size[:2])), scene.lattice_spacing,
                   particle_volume_m3=scene.particle_volume,
                   bounds_m=(0.0, float(size[0]), 0.0, float(size[1])), **settings)

    @property
    def kernel_width_m(self) -> float:
        return self.kernel_spacings * self.spacing_m

    @property
    def volume_m3(self) -> float:
        return self.spacing_m ** 3 if self.particle_volume_m3 is None else self.particle_volume_m3

    # ------------------------------------------------------------------ set-up

    def _check(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ConfigError(f"particle positions must have shape (N, 3), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ConfigError("particle positions contain NaN or infinite values")
        return x

    def _with_ghosts(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``x`` and its mirror images in the walls and the floor (those within the kernel's reach):
        positions, the real row each stands for, and the sign of each coordinate's dependence."""
        reach = KERNEL_REACH * self.kernel_width_m
        x0, x1, y0, y1 = self.bounds_m
        pos, src, flip = x, np.arange(len(x)), np.ones_like(x)
        for axis, planes in ((0, (x0, x1)), (1, (y0, y1)), (2, (self.floor_m,))):
            new = [(pos, src, flip)]
            for plane in planes:
                near = np.abs(pos[:, axis] - plane) < reach
                g, f = pos[near].copy(), flip[near].copy()
                g[:, axis] = 2.0 * plane - g[:, axis]
                f[:, axis] = -f[:, axis]
                new.append((g, src[near], f))
            pos, src, flip = (np.concatenate(parts) for parts in zip(*new, strict=True))
        return pos, src, flip

    def _pairs(self, x: np.ndarray) -> _Pairs:
        g, h = self.grid, self.kernel_width_m
        pos, src, flip = self._with_ghosts(x)
        rows, cell, d = g.cells_near(pos[:, :2], KERNEL_REACH * h)
        ux, uy = d[:, 0] / h, d[:, 1] / h
        bx, by = bspline2(ux), bspline2(uy)
        scale = self.volume_m3 / h ** 3
        return _Pairs(source=src[rows], flip=flip[rows], cell=cell, a=scale * bx * by,
                      da_dx=scale * bspline2_derivative(ux) * by / h,
                      da_dy=scale * bx * bspline2_derivative(uy) / h, z=pos[rows, 2])

    # ------------------------------------------------------------------ the root

    def _field(self, pairs: _Pairs, z: np.ndarray, n_cells: int) -> tuple[np.ndarray, np.ndarray]:
        """φ and ∂φ/∂z along every cell's vertical at the heights ``z`` (one per cell)."""
        h = self.kernel_width_m
        u = (z[pairs.cell] - pairs.z) / h
        phi = np.bincount(pairs.cell, weights=pairs.a * bspline2(u), minlength=n_cells)
        dphi = np.bincount(pairs.cell, weights=pairs.a * bspline2_derivative(u), minlength=n_cells) / h
        return phi, dphi

    def _roots(self, pairs: _Pairs) -> tuple[np.ndarray, np.ndarray]:
        """Height of the highest φ = level crossing per cell and whether the cell has soil."""
        n_cells = self.grid.shape[0] * self.grid.shape[1]
        h, level = self.kernel_width_m, self.level
        top = np.full(n_cells, -np.inf)
        np.maximum.at(top, pairs.cell, pairs.z + KERNEL_REACH * h)   # φ = 0 from here up
        found = np.zeros(n_cells, dtype=bool)
        active = np.isfinite(top)
        above = np.where(active, top, self.floor_m)
        below = above.copy()
        step = 0.25 * h  # finer than any bump of φ ≥ ½ (a lone layer's is h wide)
        while active.any():
            z = np.maximum(above - step, self.floor_m)
            phi, _ = self._field(pairs, np.where(active, z, above), n_cells)
            hit = active & (phi >= level)
            below = np.where(hit, z, below)
            found |= hit
            active &= ~hit & (z > self.floor_m)
            above = np.where(active, z, above)
        lo, hi = below, above            # φ(lo) ≥ level > φ(hi)
        z = 0.5 * (lo + hi)
        for _ in range(NEWTON_ITERATIONS):
            phi, dphi = self._field(pairs, z, n_cells)
            f = phi - level
            lo, hi = np.where(f >= 0, z, lo), np.where(f < 0, z, hi)
            ok = dphi < 0
            newton = np.where(ok, z - f / np.where(ok, dphi, -1.0), np.nan)
            z = np.where((newton >= lo) & (newton <= hi), newton, 0.5 * (lo + hi))  # NaN: bisect
        return np.where(found, z, self.floor_m), found

    # ------------------------------------------------------------------ API

    def heights(self, x) -> np.ndarray:
        """Surface height (m) per cell, shape ``grid.shape``, of the soil of particles ``x`` (N, 3)."""
        x = self._check(x)
        return self._smoothing.smooth(self._roots(self._pairs(x))[0].reshape(self.grid.shape))

    def soil_cells(self, x) -> np.ndarray:
        """Boolean map of the cells the soil covers (the others read ``floor_m``)."""
        x = self._check(x)
        return self._roots(self._pairs(x))[1].reshape(self.grid.shape)

    def heights_and_vjp(self, x):
        """Heights and a function mapping dL/dh (grid.shape) to dL/dx (N, 3)."""
        x = self._check(x)
        pairs = self._pairs(x)
        z, found = self._roots(pairs)
        n_cells, h = len(z), self.kernel_width_m
        u = (z[pairs.cell] - pairs.z) / h
        b, db = bspline2(u), bspline2_derivative(u)
        dphi_dz = np.bincount(pairs.cell, weights=pairs.a * db, minlength=n_cells) / h
        usable = found & (dphi_dz < 0)
        inv = np.where(usable, -1.0 / np.where(usable, dphi_dz, -1.0), 0.0)   # −1 / ∂φ/∂z
        # ∂φ_c/∂(ghost x, y, z) of each pair; a ghost's coordinate follows its source's with `flip`
        dphi_dp = np.stack([pairs.da_dx * b, pairs.da_dy * b, -pairs.a * db / h], axis=1) * pairs.flip
        n = x.shape[0]

        smoothed, smoothing_vjp = self._smoothing.smooth_and_vjp(z.reshape(self.grid.shape))

        def vjp(grad_h) -> np.ndarray:
            g = smoothing_vjp(self.grid.check(grad_h, "grad_h")).reshape(-1) * inv
            w = g[pairs.cell][:, None] * dphi_dp
            return np.stack([np.bincount(pairs.source, weights=w[:, a], minlength=n) for a in range(3)],
                            axis=1)

        return smoothed, vjp
