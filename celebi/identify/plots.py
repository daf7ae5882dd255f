"""Figures of a fit: measured against simulated height maps before and after it, each parameter's
loss profile, and the fit's history (PNG, headless matplotlib)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from celebi.identify.execution import Execution  # noqa: E402
from celebi.identify.result import IdentificationResult  # noqa: E402
from celebi.report import save_figure  # noqa: E402

MAX_ROWS = 4  # executions shown in the map figure


def _map(ax, heights, grid, title, vmin, vmax, cmap="viridis"):
    x0, y0 = grid.origin
    ex, ey = grid.extent
    im = ax.imshow(np.asarray(heights).T * 1e3, origin="lower", extent=(x0, x0 + ex, y0, y0 + ey), cmap=cmap,
                   vmin=vmin, vmax=vmax, interpolation="nearest")
    ax.set_title(title, fontsize=8)
    ax.tick_params(labelsize=6)
    return im


def save_maps_png(path: str | Path, executions: Sequence[Execution], maps_start: Sequence[np.ndarray],
                  maps_fit: Sequence[np.ndarray], result: IdentificationResult) -> Path:
    """Per execution: measured before and after, simulated after at the start values and at the fit,
    and the fit's error |simulated − measured|."""
    rows = list(zip(executions, maps_start, maps_fit, result.executions, strict=False))[:MAX_ROWS]
    fig, axes = plt.subplots(len(rows), 5, figsize=(17, 2.6 * len(rows)), squeeze=False, layout="constrained")
    for r, (ex, start, fit, rep) in enumerate(rows):
        lo = 1e3 * min(ex.heights_before.min(), ex.heights_after.min(), start.min(), fit.min())
        hi = 1e3 * max(ex.heights_before.max(), ex.heights_after.max(), start.max(), fit.max())
        g = ex.grid
        _map(axes[r, 0], ex.heights_before, g, f"{ex.name}: measured before", lo, hi)
        _map(axes[r, 1], ex.heights_after, g, "measured after", lo, hi)
        _map(axes[r, 2], start, g, f"simulated, start values: L1 {rep.loss_start_m * 1e3:.2f} mm", lo, hi)
        im = _map(axes[r, 3], fit, g, f"simulated, fit: L1 {rep.loss_fit_m * 1e3:.2f} mm", lo, hi)
        fig.colorbar(im, ax=axes[r, :4].tolist(), label="height (mm)", shrink=0.8)
        err = np.abs(fit - ex.heights_after)
        im = _map(axes[r, 4], err, g, "|fit − measured|", 0.0, 1e3 * max(err.max(), 1e-6), cmap="magma")
        fig.colorbar(im, ax=axes[r, 4], label="mm", shrink=0.8)
    return _save(fig, path, tight=False)


def save_profiles_png(path: str | Path, result: IdentificationResult) -> Path:
    """Each parameter's data-loss profile around the fit (the others held), the start and the fit
    marked, and the band of the loss's sampling noise above the fit's loss."""
    reports = [r for r in result.reports.values() if r.profile]
    n = max(1, len(reports))
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.0), squeeze=False)
    for ax, rep in zip(axes[0], reports, strict=False):
        v = [p.value for p in rep.profile]
        loss = [p.loss_m * 1e3 for p in rep.profile]
        ax.plot(v, loss, "o-", color="C0")
        ax.axvline(rep.value, color="C2", label=f"fit {rep.value:.3g}")
        ax.axvline(rep.start, color="C3", ls="--", label=f"start {rep.start:.3g}")
        if np.isfinite(result.loss_noise_m):
            base = min(loss)
            ax.axhspan(base, base + result.loss_noise_m * 1e3, color="0.85", label="loss noise (1σ)")
        width = "not determined" if rep.half_width is None else f"±{rep.half_width:.2g} {rep.unit}"
        ax.set_title(f"{rep.name}: {width}", fontsize=9)
        ax.set_xlabel(f"{rep.name} ({rep.unit})", fontsize=8)
        ax.set_ylabel("mean L1 (mm)", fontsize=8)
        ax.legend(fontsize=6)
    return _save(fig, path)


def save_history_png(path: str | Path, result: IdentificationResult) -> Path:
    """The data loss and every parameter (normalised to its bounds) per iteration."""
    its = [r.iteration for r in result.iterations]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.2))
    a.plot(its, [r.loss_m * 1e3 for r in result.iterations], "o-")
    if result.floor_m is not None:
        a.axhline(result.floor_m * 1e3, color="0.5", ls=":", label="floor of a reading")
        a.legend(fontsize=7)
    a.set_xlabel("iteration")
    a.set_ylabel("mean L1 (mm)")
    for name in result.parameters:
        rep = result.reports[name]
        z = [2 * (r.values[name] - rep.lo) / (rep.hi - rep.lo) - 1 for r in result.iterations]
        b.plot(its, z, "o-", label=name)
    b.axvline(result.best_iteration, color="0.5", ls=":")
    b.set_ylim(-1.05, 1.05)
    b.set_xlabel("iteration")
    b.set_ylabel("normalised value")
    b.legend(fontsize=7)
    return _save(fig, path)


def save_result_figures(result: IdentificationResult, folder: str | Path, stem: str = "") -> list[Path]:
    """A fit's figures from its result alone: ``<stem>profiles.png`` (when it has loss profiles) and
    ``<stem>history.png`` in ``folder`` — what `celebi identify fit` writes, and what `celebi identify
    plots` redraws from a saved ``result.json``."""
    folder = Path(folder)
    paths = [save_history_png(folder / f"{stem}history.png", result)]
    if any(r.profile for r in result.reports.values()):
        paths.insert(0, save_profiles_png(folder / f"{stem}profiles.png", result))
    return paths


def _save(fig, path, tight: bool = True) -> Path:
    return save_figure(fig, path, dpi=110, tight=tight)
