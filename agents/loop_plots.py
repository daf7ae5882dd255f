"""Figures of execute and the closed loop: a bare skill's before/after, measured vs predicted height
maps of a round, loss per round."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _panels(path: Path, grid, panels, title: str, shape: tuple[int, int], size: tuple[float, float]) -> Path:
    """Height maps (shared colour scale) and differences (symmetric scale), mm, each with a colour bar;
    a panel is a difference when its name has a "−"."""
    x0, y0 = grid.origin
    ex, ey = grid.extent
    heights = [a for name, a in panels if "−" not in name]
    diffs = [a for name, a in panels if "−" in name]
    lo = 1e3 * min(float(np.min(a)) for a in heights)
    hi = 1e3 * max(float(np.max(a)) for a in heights)
    d = max(1e3 * max(float(np.max(np.abs(a))) for a in diffs), 1e-6)
    fig, axes = plt.subplots(*shape, figsize=size, squeeze=False)
    for ax, (name, a) in zip(axes.ravel(), panels, strict=True):
        diff = "−" in name
        im = ax.imshow(
            a.T * 1e3,
            origin="lower",
            extent=(x0, x0 + ex, y0, y0 + ey),
            interpolation="nearest",
            cmap="RdBu_r" if diff else "viridis",
            vmin=-d if diff else lo,
            vmax=d if diff else hi,
        )
        ax.set_title(name)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        fig.colorbar(im, ax=ax, label="difference (mm)" if diff else "height (mm)", shrink=0.8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save_change_plot(path: Path, before: np.ndarray, after: np.ndarray, grid, title: str) -> Path:
    """A bare skill's result: the surface before, after, and after − before (mm, colour bars)."""
    panels = [("before", before), ("after", after), ("after − before", after - before)]
    return _panels(path, grid, panels, title, (3, 1), (6.4, 9.0))


def save_round_plot(
    path: Path, task, measured: np.ndarray, ideal: np.ndarray, planned: np.ndarray, title: str
) -> Path:
    """Measured, target, both predictions and their differences from the measurement (mm, colour bars)."""
    panels = [
        ("measured", measured),
        ("target", task.target),
        ("predicted, ideal timing", ideal),
        ("predicted, planned timing", planned),
        ("ideal − measured", ideal - measured),
        ("planned − measured", planned - measured),
    ]
    return _panels(path, task.grid, panels, title, (3, 2), (11, 8))


def save_loss_plot(path: Path, records) -> Path:
    """Measured and predicted loss per round, each timing's prediction error beside the prediction's
    floor (what two predictions from other samplings of the soil differ by), and the soil the model
    predicted each round with (the friction angle; the Coulomb frictions on the right axis)."""
    k = [r.index for r in records]
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 3.6))
    a.plot(k, [1e3 * r.measured_loss for r in records], "o-", label="measured")
    a.plot(k, [1e3 * r.predicted_loss_ideal for r in records], "s--", label="predicted (ideal timing)")
    a.plot(k, [1e3 * r.predicted_loss_planned for r in records], "^--", label="predicted (planned timing)")
    a.set_xlabel("round")
    a.set_ylabel("L1 loss vs target (mm)")
    a.legend(fontsize=8)
    b.plot(k, [1e3 * r.prediction_error_ideal_m for r in records], "s-", label="ideal timing")
    b.plot(k, [1e3 * r.prediction_error_planned_m for r in records], "^-", label="planned timing")
    floors = [np.nan if r.prediction_floor_ideal_m is None else 1e3 * r.prediction_floor_ideal_m
              for r in records]
    b.plot(k, floors, "k:", label="floor of the prediction")
    b.set_xlabel("round")
    b.set_ylabel("mean |predicted − measured| (mm)")
    b.legend(fontsize=8)
    _soil_panel(c, records)
    for ax in (a, b, c):
        ax.set_xticks(k)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _soil_panel(ax, records) -> None:
    """The model's soil per round (``model_soil``: what the round predicted with)."""
    k = [r.index for r in records]
    names = list(records[0].model_soil or {}) if records else []
    twin = ax.twinx() if any(n != "friction_angle_deg" for n in names) else None
    for i, name in enumerate(names):
        on = ax if name == "friction_angle_deg" else twin
        on.plot(k, [(r.model_soil or {}).get(name, np.nan) for r in records], "o-" if on is ax else "x--",
                color=f"C{i}", label=name)
    ax.set_xlabel("round")
    ax.set_ylabel("friction angle (°)")
    ax.set_title("model soil predicted with", fontsize=9)
    if twin is not None:
        twin.set_ylabel("Coulomb friction")
        twin.legend(fontsize=7, loc="lower right")
    if names:
        ax.legend(fontsize=7, loc="upper left")
