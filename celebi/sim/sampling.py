"""Initial particle positions: a jittered lattice filling the soil box."""

from __future__ import annotations

import numpy as np


def sample_box(box_min, box_max, spacing: float, jitter: float, seed: int) -> tuple[np.ndarray, float]:
    """Particles (N, 3) and the rest volume (m³) of each, on a lattice of ``spacing`` (m) inside
    the box, each moved by up to
    ``±jitter·spacing/2`` per axis with a generator seeded by ``seed``.

    The lattice step is adjusted per axis to fit the box exactly, so the rest volume is the box
    volume over N; a lattice (rather than uniform random points) keeps the initial density uniform.
    """
    box_min, box_max = np.asarray(box_min, float), np.asarray(box_max, float)
    counts = np.maximum(1, np.round((box_max - box_min) / spacing).astype(int))
    step = (box_max - box_min) / counts
    axes = [box_min[a] + (np.arange(counts[a]) + 0.5) * step[a] for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    grid += rng.uniform(-0.5, 0.5, grid.shape) * jitter * step
    return grid, float(np.prod(step))
