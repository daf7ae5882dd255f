"""`celebi rollout` and `celebi tasks ...`: run a skill of a task and measure it; regenerate tasks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from celebi.cli import DEFAULT_PROFILE, ArchOption, DeterministicOption, runtime_options
from celebi.config_io import parse_floats, parse_list
from celebi.errors import ConfigError, exit_codes
from celebi.report import RUNS_DIR, new_run_folder

tasks_app = typer.Typer(help="The eight excavation and levelling tasks.", no_args_is_help=True)


def parse_theta(text: str, flag: str = "--theta") -> np.ndarray:
    """'0.1,-0.3,…' → array; a non-number is an error naming its position."""
    return np.array(parse_floats(text, flag))


ProfileOption = Annotated[str, typer.Option(
    help=f"Experiment profile of the task: default (the packaged tasks), cpu or a profile TOML "
         f"(default: {DEFAULT_PROFILE}).")]


def write_rollout(result, task, out: Path) -> dict[str, Path]:
    """Write heights (.npy, .png), features.json, summary.json, waypoints.json and particles.npy."""
    from celebi.tasks.plots import save_height_map_png

    out.mkdir(parents=True, exist_ok=True)
    paths = {k: out / v for k, v in {
        "heights": "heights.npy", "png": "heights.png", "features": "features.json",
        "summary": "summary.json", "waypoints": "waypoints.json", "particles": "particles.npy"}.items()}
    np.save(paths["heights"], result.heights)
    np.save(paths["particles"], result.particles.astype(np.float32))
    save_height_map_png(paths["png"], result.heights, task.grid, target=task.target,
                        waypoints=result.waypoints, title=f"{task.name}: loss {result.loss * 1e3:.2f} mm")
    features = {"kind": task.kind, "reference_m": task.spec.reference_m, **result.features.to_dict(),
                "target": task.target_features().to_dict()}
    paths["features"].write_text(json.dumps(features, indent=2))
    paths["summary"].write_text(json.dumps({**result.summary(), "scene": str(task.scene_path())}, indent=2))
    result.waypoints.save(paths["waypoints"])
    return paths


@exit_codes()
def rollout_command(
    task: Annotated[str, typer.Option("--task", help="Task name (excavate-1 … level-4) or task TOML path.")],
    theta: Annotated[str, typer.Option("--theta", help="Comma-separated Θ in [-1, 1]: --theta=0.1,-0.3,0")],
    out: Annotated[Path | None, typer.Option(
        "--out", help="Output folder (default: a new runs/rollout-<task>-<time>).")] = None,
    arch: ArchOption = "auto",
    deterministic: DeterministicOption = False,
    grad: Annotated[bool, typer.Option("--grad", help="Also back-propagate: print and save dL/dΘ.")] = False,
    samplings: Annotated[int, typer.Option(
        help="Read the mean height map of K environment draws (seed 0) instead of one rollout from "
             "the nominal start.")] = 1,
) -> None:
    """Run a skill of a task in the simulator; write its height map, features and loss (and dL/dΘ),
    with the loss's floor."""
    from celebi.perception.floor import format_floor
    from celebi.tasks.environment import environment_draws
    from celebi.tasks.rollout import expected_rollout, make_simulator
    from celebi.tasks.task import Task

    values = parse_theta(theta)
    t = Task.load(task)
    t.skill.plan(values)                      # validate Θ before building a simulator
    if not 1 <= samplings <= 64:
        raise ConfigError(f"--samplings must lie in [1, 64], got {samplings}")
    envs = [None] if samplings == 1 else environment_draws(0, samplings)
    result = expected_rollout(t, values, envs, with_grad=grad,
                              sim=make_simulator(t, arch=arch, deterministic=deterministic))
    paths = write_rollout(result, t, out if out is not None else new_run_folder(f"rollout-{Path(task).stem}"))
    spread = f", spread of the draws' losses {result.loss_spread_m * 1e3:.3f} mm" if samplings > 1 else ""
    typer.echo(f"{t.name}: loss {result.loss * 1e3:.3f} mm ({format_floor(result.floor_m)}, "
               f"{result.samplings} draw(s){spread}), features {result.features.to_dict()}")
    if grad:
        typer.echo("dL/dΘ (m per unit Θ): " + ", ".join(
            f"{name} {g:+.4g}" for name, g in zip(t.skill.param_names, result.grad_theta, strict=True)))
    typer.echo(f"wrote {paths['heights'].parent}")


EstimatorOption = Annotated[str, typer.Option(help="exact (reverse mode) or smoothed.")]
SigmaOption = Annotated[float, typer.Option(help="Θ scale of the smoothed estimator.")]
DirectionsOption = Annotated[int, typer.Option(help="Random directions of the smoothed estimator.")]


def gradient_estimator(method: str, sigma: float, directions: int):
    """The validated `GradientEstimator` of the command-line options."""
    from celebi.config_io import validate_config
    from celebi.tasks.estimators import GradientEstimator

    return validate_config(GradientEstimator, {"method": method, "sigma": sigma, "directions": directions},
                           "gradient estimator")


@exit_codes()
def gradcheck_command(
    task: Annotated[str, typer.Option("--task", help="Task name (excavate-1 … level-4) or task TOML path.")],
    theta: Annotated[str, typer.Option("--theta", help="Comma-separated Θ in [-1, 1]: --theta=0,0,0,0,0")],
    eps: Annotated[str, typer.Option("--eps", help="Comma-separated step sizes of the central differences.")]
    = "0.05,0.15",
    profile: ProfileOption = DEFAULT_PROFILE,
    samples: Annotated[int, typer.Option(min=1, help="Average both sides over K environment samples.")]
    = 1,
    out: Annotated[Path | None, typer.Option("--out", help="Write the check as JSON to this file.")] = None,
    arch: ArchOption = "auto",
    precision: Annotated[str, typer.Option(help="f32 (what optimisers use) or f64.")] = "f32",
    estimator: EstimatorOption = "exact",
    sigma: SigmaOption = 0.05,
    directions: DirectionsOption = 2,
    scan: Annotated[str | None, typer.Option(
        help="Instead: scan the loss along this parameter (with reverse-mode slopes), JSON + PNG at --out "
             "(default: runs/scan-<task>-<parameter>.json).")] = None,
    width: Annotated[float, typer.Option(help="Half-width of the scan in Θ.")] = 0.02,
    points: Annotated[int, typer.Option(min=3, help="Rollouts of the scan.")] = 41,
    deterministic: DeterministicOption = False,
) -> None:
    """Compare dL/dΘ from reverse mode with central differences of the same loss (like gradcheck);
    ``--scan PARAM`` plots the loss along one parameter with reverse-mode slopes instead."""
    from celebi.perception.floor import format_floor
    from celebi.tasks.gradcheck import check_gradient, check_inputs, scan_loss
    from celebi.tasks.rollout import make_simulator
    from celebi.tasks.task import Task

    packaged = task.endswith(".toml") or profile == "default"
    t = Task.load(task) if packaged else _profile_task(profile, task)
    values, steps = check_inputs(t, parse_theta(theta), parse_theta(eps, "--eps"))
    t.skill.plan(values)
    runtime = runtime_options(arch, precision, deterministic)
    how = gradient_estimator(estimator, sigma, directions)
    if scan is not None:
        check_inputs(t, values, [width])
        if scan not in t.skill.param_names:
            raise ConfigError(f"--scan must be one of {', '.join(t.skill.param_names)}, got {scan!r}")
    sim = make_simulator(t, **runtime)
    if scan is not None:
        result = scan_loss(t, values, scan, width, points, sim, progress=True)
        target = out if out is not None else RUNS_DIR / f"scan-{t.name}-{scan}.json"
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps(result.to_dict(), indent=2))
        result.plot(target.with_suffix(".png"))
        typer.echo(f"wrote {target} and {target.with_suffix('.png')}")
        return
    check = check_gradient(t, values, eps=steps, sim=sim, samples=samples, progress=True, estimator=how)
    typer.echo(f"{t.name} at Θ = {values.tolist()}: loss {check.loss * 1e3:.3f} mm "
               f"({format_floor(check.floor_m)}), {check.samples} environment sample(s), "
               f"estimator {check.estimator}")
    typer.echo(check.table())
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(check.to_dict(), indent=2))
        typer.echo(f"wrote {out}")


@tasks_app.command("generate")
@exit_codes()
def generate_command(
    out: Annotated[Path | None, typer.Option("--out", help="Folder for the task files (default: packaged).")]
    = None,
    scene: Annotated[str, typer.Option(help="Packaged scene name or scene TOML path.")] = "default",
    only: Annotated[str | None, typer.Option(help="Comma-separated excavation tasks (default: all four).")]
    = None,
) -> None:
    """Regenerate the task files deterministically (runs the simulator on the CPU, a few minutes)."""
    from celebi.tasks.generate import generate_tasks
    from celebi.tasks.task import DATA_DIR

    written = generate_tasks(out if out is not None else DATA_DIR, scene=scene,
                             names=parse_list(only) if only else None)
    for p in written:
        typer.echo(f"wrote {p}")


@tasks_app.command("list")
@exit_codes()
def list_command() -> None:
    """The packaged tasks and their target features."""
    from celebi.tasks.task import Task, list_tasks

    for name in list_tasks():
        t = Task.load(name)
        typer.echo(f"{name:12s} {t.spec.description}  target {t.target_features().to_dict()}")


@exit_codes()
def gradient_report_command(
    profile: ProfileOption = DEFAULT_PROFILE,
    tasks: Annotated[str, typer.Option(help="Comma-separated task names, or 'all'.")] = "all",
    random: Annotated[int, typer.Option(min=0, help="Random Θ per task besides Θ = 0.")] = 2,
    eps: Annotated[str, typer.Option("--eps", help="Comma-separated step sizes of the central differences.")]
    = "0.05,0.15",
    samples: Annotated[int, typer.Option(min=1, help="Average both sides over K environment samples.")] = 1,
    out: Annotated[Path, typer.Option("--out", help="Folder for gradient_quality.json/.csv/.png.")]
    = Path("runs/gradient-quality"),
    doc: Annotated[Path | None, typer.Option(help="Also write the table into this markdown file's "
                                                   "'gradient-quality-<profile>-<estimator>' block.")] = None,
    arch: ArchOption = "auto",
    estimator: EstimatorOption = "exact",
    sigma: SigmaOption = 0.05,
    directions: DirectionsOption = 2,
    from_json: Annotated[Path | None, typer.Option(help="Only re-render a saved gradient_quality.json.")]
    = None,
) -> None:
    """Whole-skill gradient quality: reverse mode vs central differences on every task at a few Θ."""
    from celebi.report import update_benchmarks_doc
    from celebi.tasks.gradient_report import load_checks, markdown_table, write_report
    from celebi.tasks.profiles import load_profile

    prof = load_profile(profile)
    how = gradient_estimator(estimator, sigma, directions)
    if from_json is not None:
        checks = load_checks(from_json)
    else:
        checks = _run_gradient_report(prof, tasks, random, eps, samples, how, arch)
    table = markdown_table(checks)
    method = checks[0].estimator  # the saved report's, with --from-json
    paths = write_report(checks, out, f"whole-skill dL/dΘ ({method}) vs central differences, "
                                      f"profile {prof.name}")
    typer.echo(table)
    if doc is not None:
        update_benchmarks_doc(f"gradient-quality-{prof.name}-{method}", table, doc)
        typer.echo(f"wrote the table into {doc}")
    typer.echo(f"wrote {paths['json'].parent}")


def _run_gradient_report(prof, tasks: str, random: int, eps: str, samples: int, how, arch: str):
    """The checks of `gradient_report_command` (tasks of profile ``prof``, ``how`` the estimator)."""
    from celebi.tasks.gradient_report import gradient_quality
    from celebi.tasks.rollout import make_simulator
    from celebi.tasks.task import list_tasks

    folder = prof.ensure_tasks()
    names = list_tasks(folder) if tasks == "all" else parse_list(tasks)
    chosen = [prof.task(n) for n in names]
    steps = list(parse_floats(eps, "--eps"))
    return gradient_quality(chosen, lambda t: make_simulator(t, arch=arch), n_random=random, eps=steps,
                            samples=samples, progress=True, estimator=how)


def _profile_task(profile: str, name: str):
    """Task ``name`` of an experiment profile (generated into the cache the first time)."""
    from celebi.tasks.profiles import load_profile

    return load_profile(profile).task(name)
