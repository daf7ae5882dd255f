"""The task loss: pixel-wise mean L1 between an observed and a target height map (paper, §III)."""

from __future__ import annotations

import numpy as np

from celebi.errors import ConfigError


def l1_loss(
    heights: np.ndarray, target: np.ndarray, mask: np.ndarray | None = None
) -> tuple[float, np.ndarray]:
    """Mean |h − h*| (m) over the cells of ``mask`` (all cells if None) and its gradient dL/dh.

    The gradient is sign(h − h*) / n_cells, with 0 where the maps agree exactly (a subgradient).
    """
    h = np.asarray(heights, dtype=float)
    t = np.asarray(target, dtype=float)
    if h.shape != t.shape:
        raise ConfigError(f"height map shape {h.shape} does not match the target's {t.shape}")
    if not (np.all(np.isfinite(h)) and np.all(np.isfinite(t))):
        raise ConfigError("height maps for the L1 loss must be finite (fill empty cells first)")
    m = np.ones(h.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != h.shape:
        raise ConfigError(f"loss mask shape {m.shape} does not match the height map's {h.shape}")
    n = int(m.sum())
    if n == 0:
        raise ConfigError("loss mask selects no cells")
    diff = np.where(m, h - t, 0.0)
    return float(np.abs(diff).sum() / n), np.sign(diff) / n
