"""The comparison's tables and figures, made from an experiment folder's data alone.

Everything here reads only the folder `celebi.experiments.runner` writes (experiment.json and the
run JSONs), so a reader with a fresh clone regenerates docs/optimisation.md's comparison from the
committed results (`celebi experiment report DIR --docs docs/optimisation.md`, the blocks between
``<!-- begin comparison-... -->`` markers) and a test checks that the committed tables are what
the committed data makes.

What is reported, and why (issue 30):

- **The loss reached** is the final Θ's loss read on fresh environment draws no run optimised on
  (`celebi.experiments.evaluate`), not the best training rollout (the luckiest reading of one
  draw); the best Θ's evaluated loss and the training best stand beside it, and the evaluation's
  floor beside every number. Methods are ranked by it.
- **Statistics** (`celebi.experiments.stats`): sample std (ddof 1), a 95 % t interval, and a
  paired Wilcoxon signed-rank test of causal guidance against each baseline per task.
- **Convergence** (`celebi.experiments.convergence`): the cost to reach a threshold common to all
  methods of a task and seed; a run that never reaches it has not converged.
- **Compute** (`celebi.experiments.budget`): forward-rollout equivalents (FRE) per run, the causal
  map's in full and amortised, and the gradient-cost ratio the runs' own CPU times give.
- **Seeds** are reported in two groups: those the rules were designed on and the held-out seeds
  experiment.json named before the runs.
- **The levelling guidance's phases** (`phase_occupancy`): which phase each causal levelling run sat
  in, epoch by epoch, whether a parameter ran into its bound, whether the run ended above its best —
  what says why a rule helps or hurts.

Curves: x is the cost in gradient-epoch equivalents (FRE / one gradient epoch's FRE) or in FRE;
a gradient method's curve is the loss of its j-th Θ, CMA-ES's the best so far (its candidates are
samples, not a trajectory), and every method's best so far is drawn in the cost figure.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from celebi.experiments.budget import DEFAULT_GRADIENT_COST_RATIO, epoch_cost  # noqa: E402
from celebi.experiments.convergence import (  # noqa: E402
    ConvergenceConfig,
    common_threshold,
    reached,
    shared_start,
)
from celebi.experiments.maps_report import (  # noqa: E402
    map_figure_paths,
    map_files,
    maps_markdown,
    redraw_figures,
)
from celebi.experiments.optimise import EXPERIMENT_METHODS  # noqa: E402
from celebi.experiments.stats import ALPHA, describe, paired_test  # noqa: E402
from celebi.optim.methods import ABLATIONS  # noqa: E402
from celebi.report import save_figure  # noqa: E402

COLORS = {"causal": "tab:red", "rmsprop-0.1": "tab:blue", "rmsprop-0.01": "tab:green", "cma-es": "tab:purple"}
BASELINES = ("rmsprop-0.1", "rmsprop-0.01", "cma-es")
#: the line of each causal-guidance ablation (`celebi.optim.methods.ABLATIONS`), in its table's order
ABLATION_COLORS = dict(zip(ABLATIONS, ("tab:orange", "tab:brown", "tab:olive", "tab:pink", "tab:cyan",
                                       "tab:gray"), strict=False))


def style(method: str) -> dict:
    """Line colour of the method's rule (an ablation its own); smoothed-gradient variants dashed."""
    if method in ABLATION_COLORS:
        return {"color": ABLATION_COLORS[method], "ls": "-."}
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


def load_experiment(out: str | Path) -> dict:
    path = Path(out) / "experiment.json"
    return json.loads(path.read_text()) if path.is_file() else {}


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


def _ratio(run: dict) -> float:
    settings = run.get("settings", {}).get("run", {})
    return float(settings.get("gradient_cost_ratio", DEFAULT_GRADIENT_COST_RATIO))


def _samplings(run: dict) -> int:
    return int(run.get("settings", {}).get("run", {}).get("samplings", 1))


def epoch_equivalents(run: dict) -> np.ndarray:
    """Each record's cost in gradient epochs (FRE / one plain gradient epoch's FRE)."""
    unit = epoch_cost(True, _samplings(run), _ratio(run))
    return np.array([r["cost_fre"] / unit if r.get("cost_fre") is not None else r["epoch"]
                     for r in run["records"]])


def curve(run: dict) -> np.ndarray:
    key = "best_loss_m" if run["method"] == "cma-es" else "loss_m"
    return np.array([r[key] for r in run["records"]])


def seed_group(seed: int, held_out: set[int]) -> str:
    return "held-out" if seed in held_out else "design"


def _seed_text(seeds: list[int]) -> str:
    seeds = sorted(seeds)
    if seeds and seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"{seeds[0]}–{seeds[-1]}"
    return ", ".join(map(str, seeds))


def _evaluated(run: dict, which: str = "final") -> float:
    ev = run.get("evaluation")
    return math.nan if ev is None else float(ev[which]["loss_m"])


def _method_order(methods) -> list[str]:
    order = {m: i for i, m in enumerate(EXPERIMENT_METHODS)}
    return sorted(set(methods), key=lambda m: order.get(m, 99))


def _task_order(tasks) -> list[str]:
    return sorted(set(tasks), key=lambda t: (not t.startswith("excavate"), t))


def analyse(runs: list[dict], experiment: dict, config: ConvergenceConfig | None = None) -> dict:
    """Rows per (task, seed group, method), paired tests, thresholds, cost: plain data, the summary."""
    config = config or ConvergenceConfig()
    held_out = {int(s) for s in experiment.get("held_out_seeds", [])}
    runs = paired_runs(runs)
    by_seed: dict[tuple[str, int], list[dict]] = {}
    for r in runs:
        by_seed.setdefault((r["task"], r["seed"]), []).append(r)
    thresholds, reach = {}, {}
    for (task, seed), rs in by_seed.items():
        start, floor = shared_start(rs)
        t = common_threshold(start, floor, config)
        thresholds[f"{task}/{seed}"] = {"start_loss_m": start, "floor_m": floor, "threshold_m": t}
        for r in rs:
            reach[(task, seed, r["method"])] = reached(r, t)
    rows, tests = [], []
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in runs:
        groups.setdefault((r["task"], seed_group(r["seed"], held_out)), []).append(r)
    for (task, group) in sorted(groups, key=lambda k: (_task_order([k[0]]), k[0], k[1] != "design")):
        rs = groups[(task, group)]
        seeds = sorted({r["seed"] for r in rs})
        by_method = {m: sorted((r for r in rs if r["method"] == m), key=lambda r: r["seed"])
                     for m in _method_order(r["method"] for r in rs)}
        for method, mr in by_method.items():
            hits = [reach[(task, r["seed"], method)] for r in mr]
            measured = [thresholds[f"{task}/{r['seed']}"]["threshold_m"] is not None for r in mr]
            costs = [h["cost_fre"] for h in hits if h is not None and h.get("cost_fre") is not None]
            map_cost = [r.get("causal_map_cost") for r in mr if r.get("causal_map_cost")]
            rows.append({
                "task": task, "group": group, "seeds": seeds, "method": method, "runs": len(mr),
                "start_loss_m": float(np.mean([r["records"][0]["loss_m"] for r in mr])),
                "evaluated_final_m": describe([_evaluated(r) for r in mr]),
                "evaluated_best_m": describe([_evaluated(r, "best") for r in mr]),
                "evaluated_floor_m": _mean([(r.get("evaluation") or {}).get("final", {}).get("floor_m")
                                            for r in mr]),
                "evaluation_draws": int((mr[0].get("evaluation") or {}).get("draws", 0)),
                "training_best_m": describe([min(x["best_loss_m"] for x in r["records"]) for r in mr]),
                "training_floor_m": _mean([r["records"][0].get("floor_m") for r in mr]),
                "reached": sum(h is not None for h in hits), "threshold_measured": sum(measured),
                "median_cost_to_reach_fre": float(np.median(costs)) if costs else None,
                "cost_fre_per_run": float(np.mean([r["records"][-1].get("cost_fre") or math.nan
                                                   for r in mr])),
                "rollouts_per_run": float(np.mean([r["records"][-1]["rollouts"] for r in mr])),
                "epochs_per_run": float(np.mean([len(r["records"]) for r in mr])),
                "map_fre_full": map_cost[0]["full_fre"] if map_cost else None,
                "map_fre_amortised": map_cost[0]["amortised_fre"] if map_cost else None,
                "cpu_time_s_per_run": _mean([r.get("sim_cpu_time_s", r["records"][-1].get("cpu_time_s"))
                                             for r in mr]),
                "cpu_time_s_per_epoch": _mean([cpu_per_epoch(r) for r in mr]),
            })
        # causal guidance against each baseline and each of its variants; each variant against each baseline
        pairs = [("causal", other) for other in (*BASELINES, *ABLATIONS)]
        pairs += [(variant, base) for variant in ABLATIONS for base in BASELINES]
        for method, other in pairs:
            if method in by_method and other in by_method:
                a, b = ([_evaluated(r) for r in by_method[m]] for m in (method, other))
                if not np.isfinite(a + b).all():  # runs made before the evaluation: nothing to test
                    continue
                tests.append({"task": task, "group": group, "method": method, "against": other,
                              **paired_test(a, b)})
    ranking = {}
    for r in rows:
        ranking.setdefault(f"{r['task']}/{r['group']}", []).append(r)
    ranking = {k: [r["method"] for r in sorted(v, key=lambda r: r["evaluated_final_m"]["mean"])]
               for k, v in ranking.items()}
    return {"rows": rows, "tests": tests, "ranking": ranking, "thresholds": thresholds,
            "convergence": config.model_dump(), "runs": len(runs), "measured_gradient_cost_ratio":
            measured_ratio(rows), "alpha": ALPHA, "phases": phase_occupancy(runs, held_out)}


#: a run "ends above its best" when its last epoch's loss exceeds its best epoch's by more than this
ENDS_ABOVE_BEST_M = 0.3e-3


def phase_occupancy(runs: list[dict], held_out: set[int]) -> list[dict]:
    """Per levelling task, seed group and variant of causal guidance, what its phases did (from each epoch's
    record): epochs in each phase, the runs that spent most epochs in one phase, the runs with a
    parameter at the end of its range, and the runs whose last epoch is above their best."""
    out: dict[tuple[str, str, str], dict] = {}
    for r in runs:
        records = r["records"]
        if not r["method"].startswith("causal") or not any(x.get("phase") for x in records):
            continue
        group = seed_group(r["seed"], held_out)
        row = out.setdefault((r["task"], group, r["method"]), {
            "task": r["task"], "group": group, "method": r["method"], "runs": 0, "epochs": {},
            "mostly": {}, "at_bound": {}, "ends_above_best": 0})
        row["runs"] += 1
        phases = [x.get("phase") or "—" for x in records]
        for phase in phases:
            row["epochs"][phase] = row["epochs"].get(phase, 0) + 1
        top = max(sorted(set(phases)), key=phases.count)  # a tie: the first by name, in every process
        row["mostly"][top] = row["mostly"].get(top, 0) + 1
        for n, name in enumerate(_param_names(r)):
            if any(abs(x["theta"][n]) >= 1.0 - 1e-9 for x in records):
                row["at_bound"][name] = row["at_bound"].get(name, 0) + 1
        losses = [x["loss_m"] for x in records]
        row["ends_above_best"] += int(losses[-1] > min(losses) + ENDS_ABOVE_BEST_M)
    methods = _method_order(k[2] for k in out)
    return [out[k] for k in sorted(out, key=lambda k: (k[0].startswith("level"), k[0], k[1] != "design",
                                                       methods.index(k[2])))]


def _param_names(run: dict) -> list[str]:
    """The skill's parameter names as the guidance's reasons give them ("move: ..."), else θ0, θ1, …"""
    n = len(run["records"][0]["theta"])
    for x in run["records"]:
        heads = [str(reason).split(":", 1)[0] for reason in x.get("reasons") or []]
        if len(heads) >= n and all(h.isidentifier() for h in heads[:n]):
            return heads[:n]
    return [f"θ{i}" for i in range(n)]


def phases_markdown(summary: dict) -> str:
    """The levelling guidance's phases, run by run (`phase_occupancy`)."""
    rows = summary.get("phases") or []
    if not rows:
        return "No levelling runs of causal guidance in this experiment."
    lines = ["| task | seeds | method | runs | epochs in each phase | runs mostly in one phase | "
             "runs with a parameter at its bound | runs whose last epoch is > 0.3 mm above their best |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        def listing(d: dict) -> str:
            return ", ".join(f"{k} {v}" for k, v in sorted(d.items(), key=lambda kv: -kv[1])) or "—"

        lines.append(f"| {r['task']} | {r['group']} | {r.get('method', 'causal')} | {r['runs']} | "
                     f"{listing(r['epochs'])} | "
                     f"{listing(r['mostly'])} | {listing(r['at_bound'])} | {r['ends_above_best']} |")
    return "\n".join(lines)


def cpu_per_epoch(run: dict) -> float | None:
    """The median CPU seconds of one epoch (robust to the first epoch's kernel compilation)."""
    cpu = [r.get("cpu_time_s") for r in run["records"]]
    if any(c is None for c in cpu):
        return None
    return float(np.median(np.diff([0.0, *cpu])))


def _mean(values) -> float | None:
    x = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.mean(x)) if x else None


def measured_ratio(rows: list[dict]) -> float | None:
    """CPU s per plain gradient epoch over CPU s per CMA-ES rollout (K = 1 runs): the ratio the data
    itself gives, to set beside the one the budget assumed."""
    plain = ("causal", "rmsprop-0.1", "rmsprop-0.01")
    grad = [r["cpu_time_s_per_epoch"] for r in rows if r["method"] in plain]
    fwd = [r["cpu_time_s_per_epoch"] for r in rows if r["method"] == "cma-es"]
    grad, fwd = _mean(grad), _mean(fwd)
    return None if not grad or not fwd else grad / fwd


def _mm(value, digits: int = 2) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value * 1e3:.{digits}f}"


def _stat(d: dict) -> str:
    if d["n"] == 0:
        return "—"
    if d["n"] == 1:
        return f"{_mm(d['mean'])} (one seed)"
    lo, hi = d["ci95"]
    return f"{_mm(d['mean'])} ± {_mm(d['std'])} [{_mm(lo)}, {_mm(hi)}]"


def settings_markdown(summary: dict, experiment: dict) -> str:
    """What the data is: profile, physics, commit, tasks, seeds, budget, evaluation, threshold."""
    run = experiment.get("run", {})
    git = experiment.get("git", {})
    ratio = run.get("gradient_cost_ratio", DEFAULT_GRADIENT_COST_RATIO)
    k = run.get("samplings", 1)
    epochs = experiment.get("epochs")
    budget = None if epochs is None else epochs * epoch_cost(True, k, ratio)
    modified = git.get("modified_files") or []
    measured = summary.get("measured_gradient_cost_ratio")
    commit = (f"commit `{git['commit'][:10]}`" + (f" with {len(modified)} tracked files modified "
                                                  f"({', '.join(modified)})" if modified else " (clean tree)")
              if git.get("commit") else "commit not recorded")
    # runs made before the comparison's rules (issue 30) recorded no budget in FRE and no evaluation
    budgeted = any(math.isfinite(r["cost_fre_per_run"]) for r in summary["rows"])
    evaluation = experiment.get("evaluation")
    lines = [
        f"- data: `{summary.get('folder', '')}` — {summary['runs']} complete runs; profile "
        f"`{experiment.get('profile')}`, physics fingerprint `{experiment.get('fingerprint')}`, method "
        f"fingerprint `{experiment.get('methods_fingerprint')}`, {commit}.",
        f"- tasks {', '.join(experiment.get('tasks', []))}; seeds {_seed_text(experiment.get('seeds', []))} "
        f"(held out, decided before they ran: {_seed_text(experiment.get('held_out_seeds', [])) or 'none'}); "
        f"{epochs} gradient epochs of K = {k} draw(s).",
        (f"- budget per method and run: {budget:g} forward-rollout equivalents (FRE) — a gradient rollout "
         f"counted as {ratio:g} FRE" + (f" (the runs' own CPU times give {measured:.2f})" if measured else "")
         + f"; CMA-ES gets {int(budget // k) if budget else '?'} forward rollouts." if budgeted else
         "- budget: none in FRE recorded — these runs predate equal budgets (each method's rollouts per run "
         "are in the cost table)."),
        (f"- evaluated on {evaluation.get('draws')} fresh environment draws per Θ (seeds 20,000 + seed)"
         if evaluation else "- not evaluated on fresh draws (these runs predate the evaluation)")
        + f"; convergence threshold: {summary['convergence']['fraction']:g} × the shared starting loss, at "
        f"least its floor; significance: Wilcoxon signed-rank, two-sided, p < {summary['alpha']:g}.",
    ]
    return "\n".join(lines)


def table_markdown(summary: dict) -> str:
    """The main table: evaluated final loss (the ranking), evaluated best, training best, floors,
    threshold reached, per task and seed group."""
    lines = ["| task | seeds | method | evaluated loss of the final Θ (mm), mean ± std [95 % CI] | "
             "evaluated loss of the best Θ (mm) | its floor (mm), draws | training best, one draw (mm) | "
             "its floor (mm) | reached the threshold | median cost to reach (FRE) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary["rows"]:
        ranking = summary["ranking"][f"{r['task']}/{r['group']}"]
        name = f"**{r['method']}**" if ranking and ranking[0] == r["method"] else r["method"]
        seeds = f"{r['group']} {_seed_text(r['seeds'])}"
        reach = (f"{r['reached']}/{r['runs']}" if r["threshold_measured"] else "no threshold")
        to_reach = r["median_cost_to_reach_fre"]
        lines.append(
            f"| {r['task']} | {seeds} | {name} | {_stat(r['evaluated_final_m'])} | "
            f"{_mm(r['evaluated_best_m']['mean'])} | {_mm(r['evaluated_floor_m'])}, "
            f"{r['evaluation_draws']} | {_mm(r['training_best_m']['mean'])} | {_mm(r['training_floor_m'])} | "
            f"{reach} | {'—' if to_reach is None else f'{to_reach:.0f}'} |")
    return "\n".join(lines)


def significance_markdown(summary: dict) -> str:
    """Causal guidance against each baseline and each variant of it, and each variant against each
    baseline, paired over the seeds, on the evaluated final loss."""
    lines = ["| task | seeds | difference | pairs | median difference (mm) | p | verdict |",
             "|---|---|---|---|---|---|---|"]
    for t in summary["tests"]:
        method = t.get("method", "causal")
        if t["p"] is None:
            verdict = "no test (no difference)"
        elif not t["reachable"]:
            verdict = f"not significant (n = {t['n']} cannot reach p < {summary['alpha']:g})"
        elif t["significant"]:
            verdict = f"significant: {method} {'lower' if t['median_diff'] < 0 else 'higher'}"
        else:
            verdict = "not significant"
        p = "—" if t["p"] is None else f"{t['p']:.3f}"
        lines.append(f"| {t['task']} | {t['group']} | {method} − {t['against']} | {t['n']} | "
                     f"{_mm(t['median_diff'])} | {p} | {verdict} |")
    return "\n".join(lines)


def _number(value: float | None) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.0f}"


def cost_markdown(summary: dict) -> str:
    """What each run spent: FRE, rollouts, epochs, the causal map's FRE, CPU time."""
    lines = ["| task | seeds | method | epochs | rollouts | FRE spent | + causal map FRE, amortised / full | "
             "CPU s per run | CPU s per epoch |", "|---|---|---|---|---|---|---|---|---|"]
    for r in summary["rows"]:
        cmap = "—" if r["map_fre_full"] is None else f"{r['map_fre_amortised']:g} / {r['map_fre_full']:g}"
        cpu = r["cpu_time_s_per_run"]
        per = r["cpu_time_s_per_epoch"]
        lines.append(f"| {r['task']} | {r['group']} | {r['method']} | {r['epochs_per_run']:.0f} | "
                     f"{r['rollouts_per_run']:.0f} | {_number(r['cost_fre_per_run'])} | {cmap} | "
                     f"{'—' if cpu is None else f'{cpu:.0f}'} | {'—' if per is None else f'{per:.2f}'} |")
    return "\n".join(lines)


#: the name of an experiment's blocks in docs/optimisation.md unless it is given another (a second
#: experiment folder reported in the same document names its own: ``--blocks comparison-head``)
DEFAULT_BLOCKS = "comparison"


def blocks(summary: dict, experiment: dict, prefix: str = DEFAULT_BLOCKS) -> dict[str, str]:
    """The generated blocks of docs/optimisation.md, by name (``prefix``-settings, -table, -tests where
    there is a pair to test, -cost, and -phases where the folder has levelling runs of causal guidance)."""
    named = {f"{prefix}-settings": settings_markdown(summary, experiment),
             f"{prefix}-table": table_markdown(summary)}
    if summary["tests"]:
        named[f"{prefix}-tests"] = significance_markdown(summary)
    named[f"{prefix}-cost"] = cost_markdown(summary)
    if summary.get("phases"):
        named[f"{prefix}-phases"] = phases_markdown(summary)
    return named


def _panels(tasks: list[str]):
    cols = min(4, len(tasks))
    rows_n = math.ceil(len(tasks) / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(3.8 * cols, 3.0 * rows_n), squeeze=False)
    for ax in list(axes.flat)[len(tasks):]:
        ax.axis("off")
    return fig, axes


def plot_loss_curves(runs: list[dict], path: Path, *, by: str = "epochs") -> Path:
    """Loss, mean ± std (ddof 1) over seeds, one panel per task: against the cost in gradient epochs
    (``by="epochs"``; the method's own curve) or in FRE (``by="cost"``; best so far, causal guidance
    also shifted right by its map's amortised FRE, dotted)."""
    tasks = _task_order(r["task"] for r in runs)
    fig, axes = _panels(tasks)
    for ax, task in zip(axes.flat, tasks, strict=False):
        for method in EXPERIMENT_METHODS:
            rs = [r for r in runs if r["task"] == task and r["method"] == method]
            if not rs:
                continue
            n = min(len(r["records"]) for r in rs)
            if by == "epochs":
                ys = np.array([curve(r)[:n] for r in rs]) * 1e3
                x = epoch_equivalents(rs[0])[:n]
            else:
                ys = np.array([[x["best_loss_m"] for x in r["records"][:n]] for r in rs]) * 1e3
                x = np.array([x.get("cost_fre") or x["epoch"] for x in rs[0]["records"][:n]])
            mean = ys.mean(0)
            std = ys.std(0, ddof=1) if len(ys) > 1 else np.zeros_like(mean)
            label = method + (" (best so far)" if method == "cma-es" and by == "epochs" else "")
            ax.plot(x, mean, label=label, lw=1.5, **style(method))
            ax.fill_between(x, mean - std, mean + std, color=style(method)["color"], alpha=0.15)
            shift = rs[0].get("causal_map_cost")
            if by == "cost" and shift:
                ax.plot(x + shift["amortised_fre"], mean, color=style(method)["color"], ls=":", lw=1.2,
                        label=f"{method} + map ({shift['amortised_fre']:g} FRE)")
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("cost (gradient epochs)" if by == "epochs" else "cost (forward-rollout equivalents)")
        ax.set_ylabel("L1 loss (mm)" if by == "epochs" else "best loss so far (mm)")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=7)
    what = "loss per gradient epoch of cost" if by == "epochs" else "best loss against simulator cost"
    fig.suptitle(f"Training loss (one draw), {what},\nmean ± std over all seeds", fontsize=9)
    return save_figure(fig, path, dpi=100)


def plot_evaluated(summary: dict, path: Path) -> Path:
    """The evaluated final loss per task, seed group and method: mean and 95 % interval, floor dashed."""
    keys = list(dict.fromkeys(f"{r['task']}/{r['group']}" for r in summary["rows"]))
    fig, ax = plt.subplots(figsize=(max(4.0, 1.6 * len(keys)), 3.2))
    methods = _method_order(r["method"] for r in summary["rows"])
    width = 0.8 / max(1, len(methods))
    for j, method in enumerate(methods):
        for i, key in enumerate(keys):
            row = next((r for r in summary["rows"] if f"{r['task']}/{r['group']}" == key
                        and r["method"] == method), None)
            if row is None:
                continue
            d = row["evaluated_final_m"]
            lo, hi = d["ci95"]
            err = None if not math.isfinite(lo) else [[(d["mean"] - lo) * 1e3], [(hi - d["mean"]) * 1e3]]
            ax.bar(i + (j - (len(methods) - 1) / 2) * width, d["mean"] * 1e3, width, yerr=err, capsize=2,
                   color=style(method)["color"], label=method if i == 0 else None)
            if row["evaluated_floor_m"] is not None:
                x0 = i - 0.4
                ax.plot([x0, x0 + 0.8], [row["evaluated_floor_m"] * 1e3] * 2, "k--", lw=0.8,
                        label="floor" if i == 0 and j == 0 else None)
    ax.set_xticks(range(len(keys)), keys, fontsize=7)
    ax.set_ylabel("evaluated loss (mm)")
    ax.legend(fontsize=7)
    ax.set_title("Final Θ on fresh draws:\nmean and 95 % interval over seeds", fontsize=9)
    return save_figure(fig, path, dpi=100)


def update_doc(doc: str | Path, named: dict[str, str]) -> Path:
    """Replace the blocks ``<!-- begin NAME -->`` … ``<!-- end NAME -->`` of ``doc`` that exist."""
    from celebi.errors import ConfigError
    from celebi.report import update_benchmarks_doc

    doc = Path(doc)
    if not doc.is_file():
        raise ConfigError(f"--docs must be an existing markdown file, got {doc}")
    text = doc.read_text()
    for name, markdown in named.items():
        if f"<!-- begin {name} -->" in text:
            update_benchmarks_doc(name, markdown, doc)
    return doc


def folder_name(out: Path) -> str:
    """The folder as the tables name it: relative to the repository when inside it (the same text on
    every clone), else as given."""
    from celebi.tasks.sources import CELEBI

    try:
        return Path(out).resolve().relative_to(CELEBI.parent.resolve()).as_posix()
    except ValueError:
        return Path(out).as_posix()


#: the block of docs/optimisation.md that `overview_markdown` writes (`celebi experiment report --all`)
OVERVIEW_BLOCK = "comparison-overview"


def overview_markdown(summaries: list[dict]) -> str:
    """One row per task over every folder that compares the four methods: each method's evaluated
    final loss on the held-out seeds, the lowest bold, and causal guidance against each baseline
    (the paired test of that folder), then how often it won and lost."""
    compared = ("causal", *BASELINES)
    lines = ["| task | data | " + " | ".join(compared) + " | causal against each baseline (held out) |",
             "|---|---|" + "---|" * len(compared) + "---|"]
    wins = losses = tasks = 0
    rows = []
    for summary in summaries:
        for task in _task_order({r["task"] for r in summary["rows"]}):
            got = {r["method"]: r for r in summary["rows"] if r["task"] == task and r["group"] == "held-out"}
            if not all(m in got for m in compared):
                continue
            rows.append((task, summary, got))
    for task, summary, got in sorted(rows, key=lambda x: (not x[0].startswith("excavate"), x[0])):
        means = {m: got[m]["evaluated_final_m"]["mean"] for m in compared}
        low = min(means, key=means.get)
        cells = [f"**{_mm(means[m])}**" if m == low else _mm(means[m]) for m in compared]
        verdicts = []
        tests = {t["against"]: t for t in summary["tests"] if t["task"] == task and t["group"] == "held-out"
                 and t.get("method", "causal") == "causal"}
        better = worse = 0
        for base in BASELINES:
            t = tests.get(base)
            if t is None or t["p"] is None:
                verdicts.append(f"{base}: no test")
                continue
            word = "n.s."
            if t["significant"]:
                word = "lower" if t["median_diff"] < 0 else "higher"
                better, worse = better + (word == "lower"), worse + (word == "higher")
            verdicts.append(f"{base}: {word} (p {t['p']:.3f})")
        tasks, wins, losses = tasks + 1, wins + (better == len(BASELINES)), losses + (worse > 0)
        folder = Path(summary["folder"]).name
        lines.append(f"| {task} | {folder} | " + " | ".join(cells) + " | " + "; ".join(verdicts) + " |")
    lines.append("")
    lines.append(f"Held-out seeds, evaluated final loss (mm), mean over the seeds. Of {tasks} tasks, causal "
                 f"guidance is significantly lower than every baseline on {wins} and significantly higher "
                 f"than at least one on {losses} (Wilcoxon signed-rank, two-sided, p < {ALPHA:g}).")
    return "\n".join(lines)


#: the committed experiment folders: which folder's blocks are which in docs/optimisation.md
REGISTRY = Path("docs") / "results" / "reports.toml"


@dataclass(frozen=True)
class CommittedReports:
    """What `celebi experiment report --all` rebuilds: the ``document``, each experiment folder by the
    name of its blocks, and each faithfulness block by its (reference, profile) folders of maps."""

    document: Path
    folders: dict[str, Path]
    faithfulness: dict[str, tuple[Path, Path]]
    overview: tuple[str, ...]  # the folders (by block name) the overview table reads


def committed_reports(registry: str | Path = REGISTRY) -> CommittedReports:
    """The registry ``registry`` (a TOML: ``document``; a ``[blocks]`` table of name = experiment folder;
    ``overview``, the names of the folders the overview reads (default: every one); a
    ``[faithfulness]`` table of name = [reference maps folder, profile maps folder]), paths made
    absolute (they are relative to the repository, two folders above the registry)."""
    from celebi.config_io import read_toml
    from celebi.errors import ConfigError

    registry = Path(registry)
    data = read_toml(registry, "the committed reports")
    root = registry.resolve().parents[2]
    if not isinstance(data.get("document"), str) or not isinstance(data.get("blocks"), dict):
        raise ConfigError(f"{registry}: needs document = \"…\" and a [blocks] table of name = folder")
    folders = {}
    for name, folder in data["blocks"].items():
        path = root / str(folder)
        if not (path / "experiment.json").is_file():
            raise ConfigError(f"{registry}: blocks.{name} = {folder!r} is not an experiment folder")
        folders[name] = path
    pairs = {}
    for name, pair in data.get("faithfulness", {}).items():
        if not (isinstance(pair, list) and len(pair) == 2 and all(map_files(root / str(f)) for f in pair)):
            raise ConfigError(f"{registry}: faithfulness.{name} must be [reference folder, profile folder], "
                              f"two folders of saved causal maps; got {pair!r}")
        pairs[name] = (root / str(pair[0]), root / str(pair[1]))
    overview = data.get("overview", list(folders))
    if not isinstance(overview, list) or not set(overview) <= set(folders):
        raise ConfigError(f"{registry}: overview must be a list of names from [blocks] "
                          f"({', '.join(folders)}); got {overview!r}")
    return CommittedReports(root / data["document"], folders, pairs, tuple(overview))


def folder_blocks(out: str | Path, config: ConvergenceConfig | None = None,
                  prefix: str = DEFAULT_BLOCKS) -> tuple[list[dict], dict, dict[str, str]]:
    """An experiment folder's runs, summary and generated blocks (``prefix``-…; -maps when it holds the
    causal maps its guided runs used): what `write_report` writes and the committed-results test
    checks."""
    out = Path(out)
    experiment = load_experiment(out)
    runs = paired_runs(load_runs(out))
    summary = analyse(runs, experiment, config) | {"folder": folder_name(out)}
    named = blocks(summary, experiment, prefix)
    maps = maps_markdown(out / "causal")
    if maps:
        named[f"{prefix}-maps"] = maps
    return runs, summary, named


def figure_paths(out: str | Path) -> list[Path]:
    """The figures `write_report` draws for an experiment folder (the maps' beside their JSON)."""
    out = Path(out)
    figures = [out / "figures" / f for f in ("loss_epochs.png", "loss_cost.png", "evaluated.png")]
    return figures + map_figure_paths(out / "causal")


def write_report(out: str | Path, doc: str | Path | None = None,
                 config: ConvergenceConfig | None = None, prefix: str = DEFAULT_BLOCKS) -> dict:
    """summary.json, summary.md and figures/ from the folder's data (the causal maps' figures redrawn
    from their JSON); with ``doc``, its generated blocks (named ``prefix``-…)."""
    out = Path(out)
    runs, summary, named = folder_blocks(out, config, prefix)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "summary.md").write_text("\n\n".join(named.values()) + "\n")
    if runs:
        loss_epochs, loss_cost, evaluated = figure_paths(out)[:3]
        plot_loss_curves(runs, loss_epochs, by="epochs")
        plot_loss_curves(runs, loss_cost, by="cost")
        plot_evaluated(summary, evaluated)
    redraw_figures(out / "causal")
    if doc is not None:
        update_doc(doc, named)
    return summary
