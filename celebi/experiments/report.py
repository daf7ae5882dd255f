"""Summary table and figures of an experiment folder (see `celebi.experiments.runner`).

Curves: a gradient method's epoch j is the loss at its j-th Θ; CMA-ES's is the best loss among
its first j rollouts (its candidates are samples, not a trajectory), and the best-so-far curve
of every method is kept beside it. **Epochs to converge** of a run: the first epoch from which
its best-so-far loss stays within max(0.1 mm, 5 % of its total decrease) of its final best loss
— the epoch after which the run gains no more than that. The final loss of a run is its best
loss (the Θ one would execute); the last epoch's loss is reported too for the gradient methods.
Beside the final loss stands its **floor** (`celebi.perception.floor`): the mean |Δh| two readings
of the best epoch's height map would differ by — differences between methods smaller than it
rank nothing.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from celebi.experiments.optimise import METHODS  # noqa: E402

COLORS = {"causal": "tab:red", "rmsprop-0.1": "tab:blue", "rmsprop-0.01": "tab:green", "cma-es": "tab:purple"}


def style(method: str) -> dict:
    """Line colour of the method's rule; smoothed-gradient variants dashed."""
    base, _, variant = method.partition("+")
    return {"color": COLORS[base], "ls": "--" if variant else "-"}


def load_runs(out: str | Path) -> list[dict]:
    """Every complete run under ``out/runs``."""
    runs = []
    for path in sorted(Path(out).glob("runs/*/*/seed-*.json")):
        data = json.loads(path.read_text())
        if data.get("complete"):
            runs.append(data)
    return runs


def paired_runs(runs: list[dict]) -> list[dict]:
    """The runs of the seeds every method of their task has finished.

    Every method of a seed starts from the same Θ0 and environment noise, so methods are compared
    on the same seeds only; a partly finished experiment then reports whole seed-by-seed
    comparisons, never a method's extra seeds.
    """
    methods: dict[str, set[str]] = {}
    done: dict[tuple[str, int], set[str]] = {}
    for r in runs:
        methods.setdefault(r["task"], set()).add(r["method"])
        done.setdefault((r["task"], r["seed"]), set()).add(r["method"])
    return [r for r in runs if done[(r["task"], r["seed"])] == methods[r["task"]]]


def curve(run: dict) -> np.ndarray:
    key = "best_loss_m" if run["method"] == "cma-es" else "loss_m"
    return np.array([r[key] for r in run["records"]])


def epochs_to_converge(best: np.ndarray) -> int:
    best = np.minimum.accumulate(np.asarray(best, float))
    tol = max(1e-4, 0.05 * (best[0] - best[-1]))
    within = best <= best[-1] + tol
    # first epoch from which every later epoch is within the tolerance (best is monotone)
    return int(np.argmax(within)) + 1


def _best_floor(run: dict) -> float:
    """The floor of the run's best epoch's reading (NaN where the run recorded none)."""
    best = min(run["records"], key=lambda x: x["loss_m"])
    floor = best.get("floor_m")
    return math.nan if floor is None else float(floor)


def summarise(runs: list[dict]) -> list[dict]:
    rows = []
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in runs:
        groups.setdefault((r["task"], r["method"]), []).append(r)
    order = {m: i for i, m in enumerate(METHODS)}
    for (task, method), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], order.get(kv[0][1], 9))):
        best = np.array([min(x["best_loss_m"] for x in r["records"]) for r in rs])
        last = np.array([r["records"][-1]["loss_m"] for r in rs])
        conv = np.array([epochs_to_converge([x["best_loss_m"] for x in r["records"]]) for r in rs])
        first = np.array([r["records"][0]["loss_m"] for r in rs])
        rows.append({
            "task": task, "method": method, "seeds": len(rs),
            "initial_loss_mm": float(first.mean() * 1e3),
            "final_loss_mm_mean": float(best.mean() * 1e3), "final_loss_mm_std": float(best.std() * 1e3),
            "last_loss_mm_mean": float(last.mean() * 1e3), "last_loss_mm_std": float(last.std() * 1e3),
            "epochs_to_converge_mean": float(conv.mean()), "epochs_to_converge_std": float(conv.std()),
            "rollouts_per_run": float(np.mean([r["records"][-1]["rollouts"] for r in rs])),
            "wall_time_s_per_run": float(np.mean([r.get("wall_time_s", r["records"][-1]["wall_time_s"])
                                                  for r in rs])),
            "cpu_time_s_per_run": float(np.mean([r["records"][-1].get("cpu_time_s", np.nan) for r in rs])),
            "floor_mm": float(np.mean([_best_floor(r) for r in rs]) * 1e3),
            "samplings": int(rs[0].get("settings", {}).get("run", {}).get("samplings", 1)),
        })
    return rows


def summary_markdown(rows: list[dict]) -> str:
    lines = ["| task | method | seeds | initial (mm) | final best loss (mm), mean ± std | its floor (mm), "
             "draws | last epoch (mm) | epochs to converge | rollouts / run | wall / CPU time per run (s) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        last = f"{r['last_loss_mm_mean']:.2f} ± {r['last_loss_mm_std']:.2f}"
        last = "—" if r["method"] == "cma-es" else last
        lines.append(
            f"| {r['task']} | {r['method']} | {r['seeds']} | {r['initial_loss_mm']:.2f} | "
            f"**{r['final_loss_mm_mean']:.2f}** ± {r['final_loss_mm_std']:.2f} | "
            f"{_mm(r.get('floor_mm'))}, {r.get('samplings', 1)} | {last} | "
            f"{r['epochs_to_converge_mean']:.1f} ± {r['epochs_to_converge_std']:.1f} | "
            f"{r['rollouts_per_run']:.0f} | {r['wall_time_s_per_run']:.0f} / {r['cpu_time_s_per_run']:.0f} |")
    return "\n".join(lines)


def _mm(value) -> str:
    return "not measured" if value is None or not math.isfinite(value) else f"{value:.2f}"


def ranking(rows: list[dict]) -> dict[str, list[str]]:
    """Methods per task from lowest to highest mean final loss."""
    by_task: dict[str, list[dict]] = {}
    for r in rows:
        by_task.setdefault(r["task"], []).append(r)
    return {t: [r["method"] for r in sorted(rs, key=lambda r: r["final_loss_mm_mean"])]
            for t, rs in by_task.items()}


def plot_loss_curves(runs: list[dict], path: Path) -> Path:
    """Fig. 5a: loss per epoch, mean ± std over seeds, one panel per task."""
    tasks = sorted({r["task"] for r in runs}, key=lambda t: (not t.startswith("excavate"), t))
    cols = min(4, len(tasks))
    rows_n = math.ceil(len(tasks) / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(3.6 * cols, 2.9 * rows_n), squeeze=False)
    for ax, task in zip(axes.flat, tasks, strict=False):
        for method in METHODS:
            rs = [r for r in runs if r["task"] == task and r["method"] == method]
            if not rs:
                continue
            n = min(len(r["records"]) for r in rs)
            c = np.array([curve(r)[:n] for r in rs]) * 1e3
            x = np.arange(1, n + 1)
            label = method + (" (best so far)" if method == "cma-es" else "")
            ax.plot(x, c.mean(0), label=label, lw=1.5, **style(method))
            ax.fill_between(x, c.mean(0) - c.std(0), c.mean(0) + c.std(0), color=style(method)["color"],
                            alpha=0.15)
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("epoch (rollouts)")
        ax.set_ylabel("L1 loss (mm)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(tasks):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("Loss per epoch, mean ± std over seeds (Fig. 5a)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_features(runs: list[dict], task: str, path: Path) -> Path | None:
    """Fig. 5b: each feature of the Θ rolled out per epoch against its target, mean ± std over seeds."""
    rs = [r for r in runs if r["task"] == task]
    if not rs:
        return None
    names = [k for k, v in rs[0]["records"][0]["features"].items() if not isinstance(v, bool)]
    target = rs[0]["target_features"]
    fig, axes = plt.subplots(1, len(names), figsize=(3.6 * len(names), 3.0), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        scale, unit = (1e4, "cm²") if name.endswith("_m2") else (1e3, "mm")
        for method in METHODS:
            mr = [r for r in rs if r["method"] == method]
            if not mr:
                continue
            n = min(len(r["records"]) for r in mr)
            v = np.array([[np.nan if x["features"][name] is None else x["features"][name]
                           for x in r["records"][:n]] for r in mr]) * scale
            x = np.arange(1, n + 1)
            with np.errstate(invalid="ignore"):
                mean, std = np.nanmean(v, 0), np.nanstd(v, 0)
            ax.plot(x, mean, label=method, lw=1.3, **style(method))
            ax.fill_between(x, mean - std, mean + std, color=style(method)["color"], alpha=0.12)
        if target.get(name) is not None:
            ax.axhline(target[name] * scale, color="k", ls="--", lw=1, label="target")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("epoch")
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{task}: features against their targets, mean ± std over seeds (Fig. 5b)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(out: str | Path) -> dict:
    """summary.md, summary.json and figures/ (Fig. 5a, 5b per excavation task, Fig. 6 maps)."""
    import warnings

    from celebi.causal.maps import CausalMap
    from celebi.causal.plots import save_heatmap_png

    out = Path(out)
    runs = paired_runs(load_runs(out))
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    rows = summarise(runs)
    result = {"rows": rows, "ranking": ranking(rows), "runs": len(runs)}
    (out / "summary.json").write_text(json.dumps(result, indent=1))
    (out / "summary.md").write_text(summary_markdown(rows) + "\n")
    if runs:
        plot_loss_curves(runs, figures / "fig5a_loss.png")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # epochs where no seed has the feature
            for task in sorted({r["task"] for r in runs}):
                plot_features(runs, task, figures / f"fig5b_features_{task}.png")
    for path in sorted((out / "causal").glob("*.json")):
        save_heatmap_png(CausalMap.load(path), figures / f"fig6_{path.stem}.png")
    return result
