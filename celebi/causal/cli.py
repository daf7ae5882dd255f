"""`celebi causal`: compute (or show, from the cache) a task's causal map."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from celebi.cli import DEFAULT_PROFILE
from celebi.config_io import parse_list
from celebi.errors import CelebiError, exit_codes
from celebi.report import RUNS_DIR


@exit_codes()
def causal_command(
    task: Annotated[str, typer.Option("--task", help="Task name (excavate-1 … level-4).")],
    profile: Annotated[str, typer.Option(
        help=f"Experiment profile: default (the packaged tasks), cpu or a profile TOML "
             f"(default: {DEFAULT_PROFILE}).")] = DEFAULT_PROFILE,
    samples: Annotated[int, typer.Option(help="K environment samples per β.")] = 3,
    betas: Annotated[str, typer.Option(help="Comma-separated β grid, must contain 0.")] = "-1,-0.5,0,0.5,1",
    out: Annotated[Path, typer.Option(help="Folder for the map JSON and PNGs.")] = RUNS_DIR / "causal",
    recompute: Annotated[bool, typer.Option(help="Estimate again even if the map is cached.")] = False,
) -> None:
    """Estimate the normalised ACE of every parameter on every feature (Eq. 3) by do-interventions;
    write the map as JSON, a heat map and the β response curves. A cached map is shown at once."""
    from celebi.causal.ace import AceConfig
    from celebi.causal.interventions import causal_map
    from celebi.causal.plots import save_map_files
    from celebi.tasks.profiles import load_profile

    try:
        grid = [float(b) for b in parse_list(betas)]
    except ValueError as e:
        raise CelebiError(f"--betas must be comma-separated numbers, got {betas!r}") from e
    config = AceConfig(samples=samples, betas=grid)
    t = load_profile(profile).task(task)
    # cached under $CELEBI_CACHE/causal; a simulator is built only when the map is not there
    cmap = causal_map(t, config=config, recompute=recompute)
    paths = save_map_files(cmap, out / t.name)
    typer.echo(f"{t.name} ({cmap.rollouts} rollouts, {cmap.wall_time_s:.0f} s; * = strong):")
    typer.echo(cmap.describe())
    typer.echo("wrote " + ", ".join(str(p) for p in paths.values()))
