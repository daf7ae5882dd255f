"""`celebi optimise` (one run) and `celebi experiment` (the comparison, resumable)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Annotated

import typer

from celebi.cli import DEFAULT_PROFILE
from celebi.config_io import parse_list
from celebi.errors import ConfigError, exit_codes
from celebi.report import RUNS_DIR


def _int_list(text: str, what: str, allow_empty: bool = False) -> list[int]:
    """'0-4', '0,2,3' or both ('0-4,15-24') → the ints, in order, each once ('' → none, where allowed)."""
    values: list[int] = []
    for part in parse_list(text):
        bounds = re.fullmatch(r"(\d+)-(\d+)", part)
        if bounds and int(bounds[1]) <= int(bounds[2]):
            values += range(int(bounds[1]), int(bounds[2]) + 1)
        elif re.fullmatch(r"\d+", part):
            values.append(int(part))
        else:
            raise ConfigError(f"{what} must be like '0-4', '0,2,3' or '0-4,15-24' (non-negative, ranges "
                              f"ascending), got {text!r}")
    if not values and not allow_empty:
        raise ConfigError(f"{what} must name at least one seed, got {text!r}")
    return list(dict.fromkeys(values))


ProfileOption = Annotated[str, typer.Option(
    help=f"Experiment profile: default (the packaged tasks), cpu (a coarser, faster scene) or a profile "
         f"TOML (default: {DEFAULT_PROFILE}).")]
ArchOption = Annotated[str, typer.Option(
    help="Taichi backend of the runs: auto (CUDA where the machine, or the Ray cluster, has a GPU; "
         "else the CPU), cpu or cuda.")]
OutOption = Annotated[Path, typer.Option(
    help="Experiment folder (the runs land in OUT/runs/...); rerun with the same folder to resume.")]


@exit_codes()
def optimise_command(
    task: Annotated[str, typer.Option("--task", help="Task name (excavate-1 … level-4).")],
    method: Annotated[str, typer.Option(help="causal, rmsprop-0.1, rmsprop-0.01, cma-es, or X+smoothed.")]
    = "causal",
    seed: Annotated[int, typer.Option(help="Sets Θ0 and the environment sample.")] = 0,
    epochs: Annotated[int | None, typer.Option(help="Rollouts (default: the profile's).")] = None,
    profile: ProfileOption = DEFAULT_PROFILE,
    out: OutOption = RUNS_DIR / "experiment",
    samplings: Annotated[int | None, typer.Option(
        help="Environment draws per epoch: each epoch reads the mean height map of K rollouts "
             "(default: the profile's).")] = None,
    arch: ArchOption = "auto",
) -> None:
    """Optimise one task's skill with one method and seed; writes the per-epoch JSON/CSV and a loss plot."""
    from celebi.experiments.optimise import METHODS
    from celebi.experiments.report import plot_loss_curves
    from celebi.experiments.runner import RunSpec, run_experiment
    from celebi.perception.floor import format_floor

    if method not in METHODS:
        raise ConfigError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    run_experiment(out, profile=profile, tasks=[task], seeds=[seed], methods=[method], epochs=epochs,
                   samplings=samplings, arch=arch)
    path = RunSpec(task, method, seed).json_path(out)
    run = json.loads(path.read_text())
    for r in run["records"]:
        extra = f"  phase {r['phase']}" if r.get("phase") else ""
        typer.echo(f"epoch {r['epoch']:3d}  loss {r['loss_m'] * 1e3:7.3f} mm  "
                   f"best {r['best_loss_m'] * 1e3:7.3f} mm  {format_floor(r.get('floor_m'))}  "
                   f"{r['wall_time_s']:7.1f} s{extra}")
    png = plot_loss_curves([run], path.with_suffix(".png"))
    typer.echo(f"wrote {path}, {path.with_suffix('.csv').name}, {png.name}")


experiment_command = typer.Typer(
    add_completion=False, invoke_without_command=True,
    help="Run the comparison (tasks × seeds × methods, resumable) or, with `report DIR`, rebuild its "
         "tables and figures from the data.")


@experiment_command.callback()
@exit_codes()
def experiment_run(
    ctx: typer.Context,
    out: OutOption = RUNS_DIR / "experiment",
    profile: ProfileOption = DEFAULT_PROFILE,
    tasks: Annotated[str, typer.Option(help="Comma-separated tasks (default: all eight).")]
    = ",".join(f"{k}-{i}" for k in ("excavate", "level") for i in range(1, 5)),
    seeds: Annotated[str, typer.Option(help="Seeds, e.g. 0-4 or 0,3 (the full comparison: 0-14).")] = "0-4",
    held_out: Annotated[str, typer.Option(
        help="The seeds reported apart, as not seen while the rules were designed.")] = "5-14",
    methods: Annotated[str, typer.Option(help="Comma-separated methods.")]
    = "causal,rmsprop-0.1,rmsprop-0.01,cma-es",
    epochs: Annotated[int | None, typer.Option(
        help="The budget, in gradient epochs (default: the profile's); CMA-ES gets its cost in rollouts.")]
    = None,
    gradient_cost_ratio: Annotated[float, typer.Option(
        help="A gradient rollout's cost in forward rollouts (sets CMA-ES's budget).")] = 4.0,
    eval_draws: Annotated[int, typer.Option(
        help="Fresh environment draws each run's final and best Θ are read on.")] = 4,
    ace_samples: Annotated[int, typer.Option(
        help="Environment samples per intervention of the causal maps (more: a map estimated with less "
             "noise, at that many times its cost).")] = 3,
    executor: Annotated[str, typer.Option(
        help="local (process pool), ray (a local Ray, or RAY_ADDRESS's) or ray:ADDRESS (e.g. ray:auto).")]
    = "local",
    arch: ArchOption = "auto",
    workers: Annotated[int, typer.Option(help="Local pool size.")] = 1,
    batch: Annotated[int, typer.Option(
        help="Seeds of a task and method run in lockstep on one batch simulator (1: one run per job).")] = 1,
    deterministic: Annotated[bool, typer.Option(
        "--deterministic/--threaded",
        help="Each run on one CPU thread, bit-reproducible at its commit (with --workers as many as the "
             "cores this costs no throughput); --threaded: Taichi's thread pool per run, results agree only "
             "to rounding, which the optimisers amplify (docs/optimisation.md §7).")] = True,
    report_only: Annotated[bool, typer.Option(help="Only rewrite summary and figures.")] = False,
    samplings: Annotated[int | None, typer.Option(
        help="Environment draws per epoch (default: the profile's).")] = None,
    docs: Annotated[Path | None, typer.Option(
        help="Also rewrite this document's generated comparison blocks (docs/optimisation.md).")] = None,
) -> None:
    """Run the comparison (tasks × seeds × methods; finished runs are kept), then write the
    summary (OUT/summary.md, .json) and the figures (OUT/figures)."""
    if ctx.invoked_subcommand is not None:
        return
    from celebi.causal.ace import AceConfig
    from celebi.config_io import validate_config
    from celebi.experiments.evaluate import EvaluationConfig
    from celebi.experiments.report import write_report
    from celebi.experiments.runner import run_experiment

    if not report_only:
        evaluation = validate_config(EvaluationConfig, {"draws": eval_draws}, "--eval-draws")
        ace = validate_config(AceConfig, {"samples": ace_samples}, "--ace-samples")
        run_experiment(out, profile=profile, ace=ace, tasks=parse_list(tasks),
                       seeds=_int_list(seeds, "--seeds"),
                       methods=parse_list(methods), epochs=epochs, executor=executor, workers=workers,
                       samplings=samplings, gradient_cost_ratio=gradient_cost_ratio, evaluation=evaluation,
                       held_out=_int_list(held_out, "--held-out", allow_empty=True), arch=arch, batch=batch,
                       deterministic=deterministic)
    result = write_report(out, docs)
    typer.echo((out / "summary.md").read_text())
    typer.echo(f"{result['runs']} complete runs; figures in {out / 'figures'}")


@experiment_command.command("report")
@exit_codes()
def experiment_report(
    folder: Annotated[Path | None, typer.Argument(
        help="An experiment folder (e.g. docs/results/comparison-cpu-rest); or --all.")] = None,
    all_folders: Annotated[bool, typer.Option(
        "--all", help="Every committed folder (docs/results/reports.toml), each into its own blocks of "
                      "its document, and the causal maps' faithfulness blocks: every table and figure of "
                      "docs/optimisation.md made from data.")] = False,
    docs: Annotated[Path | None, typer.Option(
        help="Rewrite this document's generated comparison blocks.")] = Path("docs/optimisation.md"),
    fraction: Annotated[float, typer.Option(
        help="Convergence threshold as a fraction of the shared starting loss.")] = 0.7,
    no_docs: Annotated[bool, typer.Option(help="Write only the folder's summary and figures.")] = False,
    blocks: Annotated[str, typer.Option(
        help="The name of the folder's blocks in --docs (<!-- begin NAME-table --> …): a second experiment "
             "reported in the same document names its own.")] = "comparison",
) -> None:
    """Rebuild the comparison's tables (summary.md/.json, the document's blocks) and figures from the
    folder's data alone (with --all, from every committed folder's)."""
    from celebi.config_io import validate_config
    from celebi.experiments.convergence import ConvergenceConfig
    from celebi.experiments.maps_report import faithfulness_markdown, redraw_figures
    from celebi.experiments.report import (
        OVERVIEW_BLOCK,
        REGISTRY,
        committed_reports,
        overview_markdown,
        update_doc,
        write_report,
    )

    config = validate_config(ConvergenceConfig, {"fraction": fraction}, "--fraction")
    if all_folders:
        if folder is not None:
            raise ConfigError("give FOLDER or --all, not both")
        registry = committed_reports(REGISTRY)
        summaries = {}
        for name, path in registry.folders.items():
            summaries[name] = write_report(path, None if no_docs else registry.document, config, prefix=name)
            typer.echo(f"{path}: {summaries[name]['runs']} complete runs → blocks {name}-…")
        named = {OVERVIEW_BLOCK: overview_markdown([summaries[name] for name in registry.overview])}
        for name, (reference, profile) in registry.faithfulness.items():
            for maps in (reference, profile):
                redraw_figures(maps)
            named[name] = faithfulness_markdown(reference, profile)
            typer.echo(f"{reference} against {profile}: the maps' signs → block {name}")
        if not no_docs:
            update_doc(registry.document, named)
        return
    if folder is None or not (folder / "experiment.json").is_file():
        raise ConfigError(f"FOLDER must be an experiment folder with experiment.json, or --all; got {folder}")
    docs = None if no_docs else docs
    if not re.fullmatch(r"[a-z][a-z0-9-]*", blocks):
        raise ConfigError(f"--blocks must be lower-case letters, digits and '-', got {blocks!r}")
    result = write_report(folder, docs, config, prefix=blocks)
    typer.echo((folder / "summary.md").read_text())
    typer.echo(f"{result['runs']} complete runs; figures in {folder / 'figures'}"
               + (f"; blocks of {docs} rewritten" if docs else ""))
