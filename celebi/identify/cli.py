"""`celebi identify ...`: fit the model's soil to recorded executions; regenerate the study's numbers.

    celebi identify fit runs/exec/push-0.npz runs/exec/push-1.npz --scene my_scene.toml \\
        --parameters friction_angle_deg,tool_friction --iterations 20 --out runs/identify-lab
    celebi identify study --out docs/data/identification_study --json docs/data/identification_study.json
    celebi identify plots docs/data/identification_study/fit-*.json --out docs/figures/identification_study

The execution format is `celebi.identify.execution`'s (``.npz``). ``fit`` writes ``result.json``
(the `IdentificationResult`), ``iterations.csv`` (one row per iteration, also written as the fit
goes), ``maps.png`` (measured vs simulated height maps before and after the fit), ``profiles.png``
(each parameter's loss profile) and ``history.png``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from celebi.cli import (
    IDENTIFY_SAMPLINGS,
    ArchOption,
    DeterministicOption,
    IdentifyGradientSamplingsOption,
    IdentifySamplingsOption,
    PrecisionOption,
    runtime_options,
)
from celebi.config_io import parse_list
from celebi.errors import ConfigError, exit_codes
from celebi.report import new_run_folder

identify_app = typer.Typer(help="Identify the soil from executions: fit, study.", no_args_is_help=True)

def config_from_options(parameters: str | None, iterations: int, learning_rate: float, samplings: int,
                        profile_points: int, prior_weight_mm: float, seed: int, particles: int | None = None,
                        gradient_samplings: int | None = None):
    """An `IdentifyConfig` from command-line values (``parameters`` comma-separated); a `ConfigError`
    naming a bad one."""
    from celebi.config_io import validate_config
    from celebi.identify.fit import IdentifyConfig

    data = {"iterations": iterations, "learning_rate": learning_rate, "samplings": samplings,
            "gradient_samplings": gradient_samplings, "profile_points": profile_points,
            "prior_weight_m": prior_weight_mm * 1e-3, "seed": seed, "n_particles": particles}
    if parameters:
        data["parameters"] = tuple(parse_list(parameters))
    return validate_config(IdentifyConfig, data, "identification settings")


@identify_app.command("fit")
@exit_codes()
def fit_command(
    executions: Annotated[list[Path], typer.Argument(
        help="Execution files (.npz, celebi.identify.execution).")],
    scene: Annotated[Path | None, typer.Option(
        help="Model scene TOML (default: the packaged default scene).")] = None,
    parameters: Annotated[str | None, typer.Option(
        help="Comma-separated parameters to fit (default: friction_angle_deg,tool_friction,wall_friction,"
             "floor_friction; also youngs_modulus, density).")] = None,
    iterations: Annotated[int, typer.Option(help="Gradient steps.")] = 15,
    learning_rate: Annotated[float, typer.Option(help="Step size, normalised units (Adam).")] = 0.1,
    samplings: IdentifySamplingsOption = IDENTIFY_SAMPLINGS,
    gradient_samplings: IdentifyGradientSamplingsOption = None,
    profile_points: Annotated[int, typer.Option(
        help="Points of each parameter's loss profile (0: none).")] = 5,
    prior_weight_mm: Annotated[float, typer.Option(help="The prior's penalty at one σ (mm of loss).")] = 0.02,
    seed: Annotated[int, typer.Option(help="Seed of the reconstructions.")] = 0,
    particles: Annotated[int | None, typer.Option(
        help="The model's particle count (default: the scene's sampling under the first start surface; "
             "a count compiles its own kernels).")] = None,
    out: Annotated[Path | None, typer.Option(
        help="Output folder (default: a new runs/identify-<time>).")] = None,
    arch: ArchOption = "auto",
    precision: PrecisionOption = "f32",
    deterministic: DeterministicOption = False,
) -> None:
    """Fit the model's soil to executions; write the result, the fit per iteration and the plots."""
    from celebi.identify.execution import load_execution
    from celebi.identify.report import fit_and_report
    from celebi.sim import load_scene

    config = config_from_options(parameters, iterations, learning_rate, samplings, profile_points,
                                 prior_weight_mm, seed, particles, gradient_samplings)
    runtime = runtime_options(arch, precision, deterministic)
    loaded = [load_execution(p) for p in executions]
    fit_and_report(loaded, load_scene(scene), config, out if out is not None else new_run_folder("identify"),
                   runtime=runtime, echo=typer.echo)


@identify_app.command("plots")
@exit_codes()
def plots_command(
    results: Annotated[list[Path], typer.Argument(help="Saved fits (result.json, or a study's fit-*.json).")],
    out: Annotated[Path | None, typer.Option(
        help="Folder for the figures (default: a new runs/identify-plots-<time>).")] = None,
) -> None:
    """Redraw fits' figures from their saved results: ``<name>-profiles.png`` and ``<name>-history.png``
    for each (e.g. the study's committed fits into docs/figures/identification_study)."""
    from pydantic import ValidationError

    from celebi.identify.plots import save_result_figures
    from celebi.identify.result import IdentificationResult

    out = out if out is not None else new_run_folder("identify-plots")
    for path in results:
        if not path.is_file():
            raise ConfigError(f"no such fit result: {path}")
        try:
            result = IdentificationResult.load_json(path)
        except (ValidationError, ValueError) as e:
            raise ConfigError(f"{path} is not a saved fit (IdentificationResult): {e}") from None
        for written in save_result_figures(result, out, f"{path.stem}-"):
            typer.echo(f"wrote {written}")


@identify_app.command("study")
@exit_codes()
def study_command(
    out: Annotated[Path | None, typer.Option(
        help="Folder for executions and fits (default: runs/...).")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the numbers here (e.g. "
                                                   "docs/data/identification_study.json; default: "
                                                   "OUT/study.json).")] = None,
    iterations: Annotated[int, typer.Option(help="Gradient steps of each fit.")] = 15,
    samplings: IdentifySamplingsOption = IDENTIFY_SAMPLINGS,
    several: Annotated[int, typer.Option(help="Executions of the several-execution fit (1-3).")] = 3,
    arch: ArchOption = "auto",
    precision: PrecisionOption = "f32",
    deterministic: DeterministicOption = False,
) -> None:
    """Known soil in a simulated world, fitted back from one push and from several; a held-out push
    predicted before and after, beside the floor of the world's true soil (docs/identification.md)."""
    from celebi.identify.study import run_study

    config = config_from_options(None, iterations, 0.1, samplings, 5, 0.02, 0)
    out = out if out is not None else new_run_folder("identify-study")
    runtime = runtime_options(arch, precision, deterministic)
    numbers = run_study(config, several=several, out=out, runtime=runtime, progress=True)
    json_path = json_path if json_path is not None else out / "study.json"
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(numbers, indent=2) + "\n")
    for label, fit in numbers["fits"].items():
        errs = ", ".join(f"{n} {e:+.3g}" for n, e in fit["errors"].items())
        typer.echo(f"fit on {label} ({len(fit['executions'])}): errors {errs}")
    h = numbers["held_out"]
    typer.echo(f"held-out {h['execution']}: L1 {h['before_fit_m'] * 1e3:.3f} mm before, "
               + ", ".join(f"{k} {v * 1e3:.3f} mm" for k, v in h.items() if k.startswith("after"))
               + f"; true soil {h['floor_true_soil_m'] * 1e3:.3f} mm; wrote {out}")
