"""`celebi sim ...`: run a scene from the command line, validate the sand against experiments (and, added
by `celebi.cli` from above the simulator, ``celebi sim bench``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console

from celebi.config_io import parse_list
from celebi.errors import CelebiError, exit_codes

sim_app = typer.Typer(help="Differentiable soil simulation: run, validate, bench.", no_args_is_help=True)
console = Console()
errors = Console(stderr=True)  # failures go to stderr, so stdout stays the command's output

ArchOpt = Annotated[str, typer.Option(help="Taichi backend: auto (CUDA if present, else CPU), cpu or cuda.")]
PrecisionOpt = Annotated[str, typer.Option(help="Floating point precision: f32 or f64.")]


def load_controls(path: Path) -> np.ndarray:
    """Controls (T×6) from .npy, or from .csv/.txt with one row per step."""
    if not path.is_file():
        raise CelebiError(f"controls file not found: {path}")
    controls = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, delimiter=",", ndmin=2)
    controls = np.asarray(controls, dtype=float)
    if controls.ndim != 2 or controls.shape[1] != 6:
        raise CelebiError(f"controls in {path} must have shape (T, 6), got {controls.shape}")
    return controls


@sim_app.command("run")
@exit_codes()
def run_command(
    out: Annotated[
        Path, typer.Option(help="Output .npz: particle positions x (N×3, m), velocities v (N×3, m/s).")
    ],
    scene: Annotated[
        Path | None, typer.Option(help="Scene TOML (default: the packaged default scene).")
    ] = None,
    steps: Annotated[
        int | None, typer.Option(min=1, help="Control steps (default: all rows of --controls).")
    ] = None,
    controls: Annotated[
        Path | None,
        typer.Option(
            help="Tool controls, T×6 (.npy or .csv): dx dy dz (m, container frame), "
            "rx ry rz (rad, tool axes). "
            "Without it the tool rests where the scene parks it."
        ),
    ] = None,
    arch: ArchOpt = "auto",
    precision: PrecisionOpt = "f32",
    deterministic: Annotated[bool, typer.Option(help="One CPU thread: bit-identical results.")] = False,
) -> None:
    """Run a scene and save the final particle state."""
    from celebi.sim import Simulator, load_scene

    cfg = load_scene(scene)
    if controls is not None:
        u = load_controls(controls)
        if steps is not None and steps > len(u):
            raise CelebiError(f"--steps {steps} exceeds the {len(u)} rows of {controls}")
        u = u[:steps] if steps is not None else u
    else:
        if steps is None:
            raise CelebiError("give --steps (or --controls)")
        u = np.zeros((steps, 6))
    sim = Simulator(cfg, arch=arch, precision=precision, deterministic=deterministic, progress=True)
    with sim:
        state = sim.run(u, progress=True)
        stats = sim.stats
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            out,
            x=state.x,
            v=state.v,
            tool_position=np.array(state.tool_pose.position),
            tool_rotvec=np.array(state.tool_pose.rotvec),
            scene=json.dumps(cfg.model_dump()),
            steps=len(u),
        )
    console.print(
        f"{sim.n_particles} particles, {stats.steps} steps ({stats.skipped_steps} in free air) in "
        f"{stats.wall_s:.1f} s on {sim.runtime.arch}/{sim.runtime.precision} → {out}"
    )


@sim_app.command("validate")
@exit_codes()
def validate_command(
    study: Annotated[
        str, typer.Option(help="Packaged study (quick, cpu, full) or a study TOML file.")
    ] = "quick",
    out: Annotated[
        Path, typer.Option(help="Folder for results.json/csv, plots and cases/ (finished cases are reused).")
    ] = Path("runs/validation"),
    series: Annotated[
        str | None, typer.Option(help="Comma-separated series of the study to run (default: all).")
    ] = None,
    figures: Annotated[
        Path | None, typer.Option(help="Also write the plots into this folder (e.g. docs/figures).")
    ] = None,
    doc: Annotated[
        Path | None,
        typer.Option(help="Markdown file whose <!-- begin validation --> block receives the tables."),
    ] = None,
    arch: ArchOpt = "cpu",
    precision: PrecisionOpt = "f32",
    fresh: Annotated[bool, typer.Option(help="Re-run cases already stored under --out.")] = False,
) -> None:
    """Validate granular flow: collapsing columns against Lube et al. (2004), with a resolution study."""
    import shutil

    from celebi.sim.validation.report import markdown_tables, plot_all, update_doc, write_tables
    from celebi.sim.validation.study import load_study, run_study

    plan = load_study(study)
    only = parse_list(series) if series else None
    results = run_study(plan, out, arch=arch, precision=precision, only=only, fresh=fresh)
    write_tables(plan, results, out)
    tables = markdown_tables(plan, results)
    title = f"# Column-collapse validation ({study})\n\n{plan.description}\n\n"
    (out / "report.md").write_text(title + tables)
    plots = plot_all(plan, results, out)
    if figures is not None:
        figures.mkdir(parents=True, exist_ok=True)
        for path in plots:
            shutil.copy(path, figures / path.name)
    if doc is not None:
        update_doc(doc, tables)
    console.print(tables, markup=False, highlight=False)
    console.print(f"→ {out}/results.json, results.csv, report.md, {', '.join(p.name for p in plots)}")
    if results.failures:
        errors.print(f"[red]{len(results.failures)} case(s) failed[/red] (listed in the report)")
        raise typer.Exit(1)
