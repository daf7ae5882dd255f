"""`celebi hw ...` (also ``python -m hw ...``): dry-run a saved waypoint path, write the UR5e URDF,
run the benchmark — without a robot. Registered with ``celebi`` as an entry point of the
``celebi.commands`` group (pyproject.toml), so the core does not name the hardware layer.

    celebi hw plan path.json                       # plan + safety verdict, default hardware config and cell
    celebi hw plan path.json --hardware my_hw.toml --cell my_cell.toml \\
        --q-current=0.3,-1.4,-2.0,-1.3,1.57,-1.25 --save trajectory.npz
    celebi hw urdf [OUT] [--tcp=X,Y,Z,RX,RY,RZ]    # write the UR5e URDF (see hw.ur5e_description)
    celebi hw bench [--no-sweep] [--no-doc]        # the benchmark (see hw.bench)

Exit status: 0 planned and safe, 1 refused (planning failed or a safety check rejected the
trajectory), 2 bad input (the path, a config or a flag cannot be read). Reports go to stdout,
failures to stderr as ``error: ...`` (`celebi.errors.exit_codes`, as every Celebi command).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from celebi.config_io import parse_floats
from celebi.errors import CelebiError, ConfigError, exit_codes

hw_app = typer.Typer(
    help="Hardware: plan a waypoint path for the UR5e, write its URDF, benchmark.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

HardwareOpt = Annotated[
    Path | None, typer.Option("--hardware", help="Hardware TOML (default: hw/defaults/hardware.toml).")
]
CellOpt = Annotated[
    str | None,
    typer.Option("--cell", help="Cell: a packaged name or a cell TOML; replaces the hardware file's own."),
]


class RefusedError(CelebiError):
    """The planner or the safety guard refused the path: nothing would be sent to a robot."""

    exit_code = 1


def _hardware(hardware: Path | None, cell: str | None):
    from hw.config import load_hardware_config

    try:
        return load_hardware_config(hardware, cell=cell)
    except CelebiError as e:
        raise ConfigError(f"cannot read the inputs: {e}") from e


@hw_app.command("plan")
@exit_codes()
def plan_command(
    path: Annotated[
        Path, typer.Argument(help="A WaypointPath JSON (WaypointPath.save, or a rollout's waypoints.json).")
    ],
    hardware: HardwareOpt = None,
    cell: CellOpt = None,
    q_current: Annotated[
        str | None,
        typer.Option(help="The robot's six joint positions (rad), comma-separated: "
                          "--q-current=0.3,-1.4,-2.0,-1.3,1.57,-1.25; adds the approach from there."),
    ] = None,
    save: Annotated[
        Path | None, typer.Option(help="Write the joint trajectory (t_s, q_rad) to this .npz if it passes.")
    ] = None,
) -> None:
    """Plan a waypoint path for the cell and run every safety check, without moving anything."""
    import numpy as np

    from celebi.geometry import WaypointPath

    q = None if q_current is None else parse_floats(q_current, "--q-current", 6, "Q1,Q2,Q3,Q4,Q5,Q6")
    hw = _hardware(hardware, cell)
    try:
        waypoints = WaypointPath.load(path)
    except CelebiError as e:
        raise ConfigError(f"cannot read the inputs: {e}") from e
    from hw.planner import plan_skill
    from hw.safety import SafetyGuard

    guard = SafetyGuard(hw)
    try:
        plan = plan_skill(waypoints, hw, q_current=q, model=guard.model)
    except CelebiError as e:
        raise RefusedError(f"refused, planning failed: {e}") from e
    typer.echo(plan.report.summary())
    traj = plan.full_trajectory()
    problems = guard.violations(traj)
    if problems:
        raise RefusedError("\n".join(f"REJECTED: {p}" for p in problems))
    typer.echo(f"safety: all checks passed ({len(traj)} samples, {traj.duration_s:.3f} s)")
    if save is not None:
        np.savez(save, t_s=traj.t_s, q_rad=traj.q, joint_names=np.array(traj.joint_names))
        typer.echo(f"wrote {save}")


@hw_app.command("urdf")
@exit_codes()
def urdf_command(
    out: Annotated[Path | None, typer.Argument(help="Output file (default: hw/ur5e.urdf).")] = None,
    tcp: Annotated[
        str | None,
        typer.Option(help="Add a 'tool' link at flange ← tool, comma-separated: --tcp=X,Y,Z,RX,RY,RZ "
                          "(m, rad)."),
    ] = None,
) -> None:
    """Write the UR5e URDF generated from Universal Robots' DH table."""
    from celebi.geometry import Pose
    from hw.ur5e_description import URDF_PATH, ur5e_urdf

    tool = None if tcp is None else parse_floats(tcp, "--tcp", 6, "X,Y,Z,RX,RY,RZ")
    out = out if out is not None else URDF_PATH
    out.write_text(ur5e_urdf(None if tool is None else Pose(tool[:3], tool[3:]).matrix()))
    typer.echo(f"wrote {out}")


@hw_app.command("bench")
@exit_codes()
def bench_command(
    hardware: HardwareOpt = None,
    cell: CellOpt = None,
    repeats: Annotated[int, typer.Option(min=1, help="Runs per figure (best and median are reported).")] = 7,
    sweep: Annotated[bool, typer.Option(help="Plan and check every Θ in {-1, 0, 1}ⁿ of both skills.")] = True,
    doc: Annotated[Path, typer.Option(help="Markdown file whose 'hw' section receives the figures.")] = Path(
        "docs/benchmarks.md"
    ),
    write_doc: Annotated[bool, typer.Option("--write-doc/--no-doc", help="Write figures into --doc.")] = True,
) -> None:
    """IK rate, whole-skill planning time, robot vs simulator timing, safety over the Θ sweep."""
    from hw.bench import run_benchmark

    hw = _hardware(hardware, cell)
    typer.echo(run_benchmark(hw, repeats=repeats, sweep=sweep, doc=doc if write_doc else None))
    if write_doc:
        typer.echo(f"\nwrote the 'hw' section of {doc}")
