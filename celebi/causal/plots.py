"""Figures of a causal map: the heat map of signed strengths (the paper's Fig. 6) and the β
response curves E[λm | do(θn = β)] ± their spread over the environment samples."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from celebi.causal.maps import CausalMap  # noqa: E402
from celebi.report import save_figure  # noqa: E402


def _unit(feature: str) -> tuple[float, str]:
    return (1e4, "cm²") if feature.endswith("_m2") else (1e3, "mm")


def save_heatmap_png(cmap: CausalMap, path: str | Path) -> Path:
    """Signed strength (polarity × mean |ACE|) per parameter × feature; strong effects framed and
    bold, each cell annotated with its value ± the noise it was judged against."""
    e = cmap.estimate
    signed = np.where(np.isfinite(e.strength), e.polarity * e.strength, np.nan)
    lim = max(float(np.nanmax(np.abs(signed))) if np.isfinite(signed).any() else 0.0, 1e-3)
    fig, ax = plt.subplots(figsize=(1.6 + 1.5 * len(cmap.features), 1.0 + 0.6 * len(cmap.params)))
    im = ax.imshow(signed, cmap="RdBu_r", vmin=-lim, vmax=lim, aspect="auto")
    for i in range(len(cmap.params)):
        for j in range(len(cmap.features)):
            if not np.isfinite(signed[i, j]):
                ax.text(j, i, "undefined", ha="center", va="center", fontsize=7, color="0.4")
                continue
            strong = bool(e.strong[i, j])
            mark = " (guarded)" if e.guarded[i, j] else ""
            ax.text(j, i, f"{signed[i, j]:+.2f}\n±{e.noise[i, j]:.2f}{mark}", ha="center", va="center",
                    fontsize=8, fontweight="bold" if strong else "normal")
            if strong:
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=2.5, ec="k"))
    ax.set_xticks(range(len(cmap.features)), cmap.features, rotation=20)
    ax.set_yticks(range(len(cmap.params)), [f"θ_{p}" for p in cmap.params])
    ax.set_title(f"{cmap.task}: causal map (framed = strong, ≥ {cmap.config.strong_threshold:g} and "
                 f"p < {cmap.config.noise_p:g}; K = {cmap.config.samples})", fontsize=9)
    fig.colorbar(im, ax=ax, label="polarity × mean |ACE|")
    return save_figure(fig, path)


def save_response_png(cmap: CausalMap, path: str | Path) -> Path:
    """E[λm | do(θn = β)] ± std over the K environment samples, one panel per feature."""
    e = cmap.estimate
    M = len(cmap.features)
    fig, axes = plt.subplots(1, M, figsize=(3.4 * M, 3.0), squeeze=False)
    for j, feat in enumerate(cmap.features):
        ax, (scale, unit) = axes[0, j], _unit(feat)
        for i, p in enumerate(cmap.params):
            style = "-" if e.strong[i, j] else ":"
            ax.errorbar(e.betas + 0.02 * (i - len(cmap.params) / 2), e.mean[i, :, j] * scale,
                        yerr=e.std[i, :, j] * scale, fmt="o" + style, ms=3, capsize=2, label=f"θ_{p}")
        ax.set_xlabel("β (do(θn = β))")
        ax.set_ylabel(f"{feat} ({unit})")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{cmap.task}: response to do-interventions (solid = strong), mean ± std over "
                 f"K = {cmap.config.samples}", fontsize=9)
    return save_figure(fig, path)


def map_paths(stem: str | Path) -> dict[str, Path]:
    """Where a map saved under ``stem`` lies: STEM.json, STEM_map.png (heat map), STEM_response.png — the
    one naming of `celebi causal --out` and an experiment's OUT/causal."""
    stem = Path(stem)
    return {"json": stem.with_name(stem.name + ".json"), "map": stem.with_name(stem.name + "_map.png"),
            "response": stem.with_name(stem.name + "_response.png")}


def _draw_figures(cmap: CausalMap, paths: dict[str, Path]) -> dict[str, Path]:
    """The heat map and the response figure at their `map_paths`."""
    return {"map": save_heatmap_png(cmap, paths["map"]),
            "response": save_response_png(cmap, paths["response"])}


def save_map_files(cmap: CausalMap, stem: str | Path) -> dict[str, Path]:
    """The map as JSON and its two figures (`map_paths`)."""
    paths = map_paths(stem)
    cmap.save(paths["json"])
    _draw_figures(cmap, paths)
    return paths


def render_map_figures(json_path: str | Path) -> dict[str, Path]:
    """Redraw a saved map's two figures from its JSON alone (`celebi experiment report --all`)."""
    json_path = Path(json_path)
    return _draw_figures(CausalMap.load(json_path), map_paths(json_path.with_suffix("")))
