"""`celebi`: one command line for the whole toolkit (simulation, rollouts, tasks, causal maps,
optimisation, benchmarks), and the commands other packages register (``celebi hw ...``).

Each command group lives beside the code it drives and is registered in `COMMANDS` by one line;
a command that a module above a group adds to it (a benchmark that plans skills, for the
simulator that knows none) is one line of `GROUP_COMMANDS`. A package above the core registers
its commands as an entry point of the ``celebi.commands`` group (``[project.entry-points.
"celebi.commands"]`` in its pyproject.toml, ``name = "module:attribute"``), so the core never
names it. A module is imported only when its command runs (an entry point also to list its help
line), so ``celebi --help`` and the commands that do not simulate never import Taichi. A
registered object is a ``typer.Typer`` (a group of commands) or a function (one command).

Words go noun then verb (``celebi sim run``, ``celebi sim bench``, ``celebi hw plan``); lists are
comma-separated (``--theta=0.1,-0.3,0``); ``--profile`` defaults to `DEFAULT_PROFILE` wherever it is
taken; a command that writes results without ``--out`` writes them under ``runs/``. Errors go to
stderr as ``error: <message>`` (`celebi.errors.exit_codes`, the one mapping of both command
trees); exit status 2 means bad input, 1 a refused or failed run.
"""

from __future__ import annotations

import functools
import importlib
from importlib.metadata import entry_points
from typing import Annotated

import typer
from typer.core import TyperCommand, TyperGroup

import celebi
from celebi.errors import ConfigError

#: command name → ("module:attribute" or None for a group made only of its `GROUP_COMMANDS`,
#: one-line help shown by ``celebi --help``)
COMMANDS: dict[str, tuple[str | None, str]] = {
    "sim": ("celebi.sim.cli:sim_app", "Differentiable soil simulation: run, validate, bench."),
    "rollout": ("celebi.tasks.cli:rollout_command", "Run a skill of a task in the simulator and measure it."),
    "gradcheck": ("celebi.tasks.cli:gradcheck_command", "Check a task's dL/dΘ against finite differences."),
    "gradient-report": ("celebi.tasks.cli:gradient_report_command",
                        "Gradient quality on every task at a few Θ (JSON, CSV, PNG, markdown)."),
    "tasks": ("celebi.tasks.cli:tasks_app", "The eight excavation and levelling tasks."),
    "perception": (None, "Height maps: the yardstick's noise floors by resolution; the surface definitions."),
    "causal": ("celebi.causal.cli:causal_command", "Compute (or show) a task's causal map."),
    "optimise": ("celebi.experiments.cli:optimise_command", "Optimise a skill on a task."),
    "experiment": ("celebi.experiments.cli:experiment_command", "The paper's tasks × seeds × methods."),
    "identify": ("celebi.identify.cli:identify_app",
                 "Identify the soil (friction angle, frictions) from executions: fit, study."),
}

#: group → {command: "module:function"}: commands a module above the group adds to it
GROUP_COMMANDS: dict[str, dict[str, str]] = {
    "sim": {"bench": "celebi.sim_bench:bench_sim_command"},
    "perception": {"bench": "celebi.heightmap_bench:bench_heightmap_command",
                   "definitions": "celebi.perception.definitions:definitions_command"},
}

#: the entry-point group through which packages above the core add commands
ENTRY_POINT_GROUP = "celebi.commands"

#: the experiment profile of every command that takes ``--profile`` when none is given: the packaged
#: tasks on the default scene, the tasks ``celebi rollout --task NAME`` and ``celebi tasks list`` show
DEFAULT_PROFILE = "default"

def _import(target: str):
    module, attribute = target.split(":")
    return getattr(importlib.import_module(module), attribute)


@functools.cache
def registered_elsewhere() -> dict[str, str]:
    """Commands other packages register (entry points of `ENTRY_POINT_GROUP`): name → "module:attr".
    A core command's name is never taken over."""
    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name not in COMMANDS}


def command_names() -> list[str]:
    return [*COMMANDS, *registered_elsewhere()]


def as_command(obj, name: str) -> TyperCommand | TyperGroup:
    """The command of a registered object: a ``typer.Typer``'s group, or a function's command."""
    if isinstance(obj, typer.Typer):
        command = typer.main.get_group(obj)
    else:
        single = typer.Typer(add_completion=False)
        single.command(name)(obj)
        command = typer.main.get_command(single)
    command.name = name
    return command


def load_command(name: str) -> TyperCommand | TyperGroup:
    """The command registered as ``name`` (imports its module), with its `GROUP_COMMANDS`."""
    if name in COMMANDS:
        target, help_line = COMMANDS[name]
        command = TyperGroup(name=name, help=help_line, no_args_is_help=True) if target is None else (
            as_command(_import(target), name))
    else:
        command = as_command(_import(registered_elsewhere()[name]), name)
    for sub, target in GROUP_COMMANDS.get(name, {}).items():
        command.add_command(as_command(_import(target), sub), sub)
    return command


class LazyCommands(TyperGroup):
    """The root group: lists the commands from their help lines, imports one only to run it."""

    def list_commands(self, ctx: typer.Context) -> list[str]:
        return [*super().list_commands(ctx), *(n for n in command_names() if n not in self.commands)]

    def get_command(self, ctx: typer.Context, name: str):
        if name in self.commands or name not in command_names():
            return super().get_command(ctx, name)
        if name in COMMANDS:
            return TyperCommand(name, help=COMMANDS[name][1])  # a stand-in for the command list
        return load_command(name)  # another package's: its help line is its own

    def resolve_command(self, ctx: typer.Context, args: list[str]):
        if args and args[0] in command_names() and args[0] not in self.commands:
            self.commands[args[0]] = load_command(args[0])  # the command that runs: import it now
        return super().resolve_command(ctx, args)


def version_option(program: str):
    """The ``--version`` option of a command tree: prints ``<program> <version>`` and exits 0."""

    def show(value: bool) -> None:
        if value:
            typer.echo(f"{program} {celebi.__version__}")
            raise typer.Exit()

    return typer.Option(False, "--version", callback=show, is_eager=True, help="Print the version and exit.")


#: the simulator's runtime on a command line (`runtime_options` checks them)
ArchOption = Annotated[str, typer.Option(help="Taichi architecture: auto, cpu or cuda.")]
PrecisionOption = Annotated[str, typer.Option(help="f32 (default) or f64.")]
DeterministicOption = Annotated[bool, typer.Option(help="One CPU thread: bit-reproducible, slower.")]

#: soil identification's K on the command lines: a fit read on 8 reconstructions of each start soil
#: reads at a floor of 0.26-0.34 mm on the smoothed yardstick (docs/identification.md; 1: 0.5-0.95 mm)
IDENTIFY_SAMPLINGS = 8
IdentifySamplingsOption = Annotated[int, typer.Option(
    help="Reconstructions of each start soil averaged (K), in batches of environments: 8 reads the fit "
         "at a floor of 0.26-0.34 mm (1: 0.5-0.95 mm).")]
IdentifyGradientSamplingsOption = Annotated[int | None, typer.Option(
    help="The steps' gradient from the first this many of the K (default: all; the loss, the choice of "
         "iterate and the floor read all K).")]


def runtime_options(arch: str, precision: str, deterministic: bool) -> dict:
    """The simulator's runtime keywords from the command line's options, checked."""
    if precision not in ("f32", "f64"):
        raise ConfigError(f"--precision must be f32 or f64, got {precision!r}")
    if arch not in ("auto", "cpu", "cuda"):
        raise ConfigError(f"--arch must be auto, cpu or cuda, got {arch!r}")
    return {"arch": arch, "precision": precision, "deterministic": deterministic}


app = typer.Typer(
    name="celebi",
    cls=LazyCommands,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(version: bool = version_option("celebi")) -> None:
    """Celebi: causality-guided soil excavation and levelling — simulation, optimisation, hardware."""


def main() -> None:
    app()


if __name__ == "__main__":
    main()
