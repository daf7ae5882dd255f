"""`celebi-agent`: the agents, one-shot execute-and-measure, the closed loop and the demo.

The same conventions as ``celebi``: ``--version``; ``--config`` is the command's own TOML (an
agent's TOML for ``robot`` and ``camera``, the loop TOML for ``loop``); ``--prefix`` on every
command that talks to a cell; ``--cell`` wherever no task names the cell, and on the loop (the cell
the agents run, e.g. a calibration file, beside its task's nominal one); lists comma-separated;
``--print-config`` (``robot``, ``camera``, ``execute``, ``loop``) prints the merged configuration
the command would use — its TOML after defaults and flags, and the Zenoh settings — as JSON and
exits 0 without starting anything.

Exit codes (`celebi.errors.exit_codes`, the one mapping of both command trees; each error of
`agents.transport.errors` carries its own): 0 success, 1 a failed run (e.g. a worker process
died), 2 bad input, 3 an agent is missing, 4 the robot is busy, 5 the request was refused
(invalid or unsafe), 6 an agent answered with an error, 7 the execution did not complete
(stopped, protective stop, lost link), 8 a recording is incomplete (a bag write failed), 143 ended
by SIGTERM (bags closed first).
"""

from __future__ import annotations

import functools
import inspect
import json
import logging
from pathlib import Path
from typing import Annotated

import typer

from agents.transport.keys import DEFAULT_PREFIX
from agents.transport.zenoh_config import CAMERA_ENDPOINT, ROBOT_ENDPOINT, ZenohSettings
from celebi.cli import (
    IDENTIFY_SAMPLINGS,
    ArchOption,
    DeterministicOption,
    IdentifyGradientSamplingsOption,
    IdentifySamplingsOption,
    PrecisionOption,
    runtime_options,
    version_option,
)
from celebi.config_io import parse_floats, parse_list
from celebi.errors import ConfigError, exit_codes
from celebi.report import RUNS_DIR

app = typer.Typer(
    name="celebi-agent",
    help="Celebi's Zenoh agents and the hardware-in-the-loop commands.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(version: bool = version_option("celebi-agent")) -> None:
    """Celebi's Zenoh agents and the hardware-in-the-loop commands."""


ZenohFile = Annotated[Path | None, typer.Option("--zenoh-config", help="Zenoh json5 configuration file.")]
Mode = Annotated[str | None, typer.Option("--mode", help="Zenoh mode: peer, client or router.")]
Listen = Annotated[
    list[str] | None,
    typer.Option("--listen", "-l", help="Zenoh listen endpoints, comma-separated (the flag may repeat)."),
]
Connect = Annotated[
    list[str] | None,
    typer.Option("--connect", "-e", help="Zenoh connect endpoints, comma-separated (the flag may repeat)."),
]
LeaseMs = Annotated[
    int | None, typer.Option("--lease-ms", help="Zenoh link lease, ms (default 5000; same on every process).")
]
ZENOH_FLAGS = {
    "zenoh_config": ZenohFile, "mode": Mode, "listen": Listen, "connect": Connect, "lease_ms": LeaseMs
}
Prefix = Annotated[str, typer.Option("--prefix", help="Key-expression prefix of the cell.")]
WaitS = Annotated[float, typer.Option(help="Wait this long for agents.")]
Verbose = Annotated[bool, typer.Option("--verbose", "-v", help="Log what the agent does.")]
PrintConfig = Annotated[bool, typer.Option(
    "--print-config", help="Print the merged configuration (TOML after defaults and flags, Zenoh settings) "
                           "as JSON and exit without starting anything.")]
CLIENT_DEFAULTS = {"connect": (ROBOT_ENDPOINT, CAMERA_ENDPOINT)}  # a client reaches both agents


def zenoh_command(**defaults: tuple[str, ...]):
    """A command with Zenoh's flags (--zenoh-config, --mode, --listen/-l, --connect/-e, --lease-ms), which it
    receives as one ``zenoh: ZenohSettings`` (``defaults``: the role's listen/connect endpoints,
    used where neither the file nor a flag sets them). Errors of the command exit with their code."""

    def decorate(fn):
        signature = inspect.signature(fn, eval_str=True)
        flags = [inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=a)
                 for n, a in ZENOH_FLAGS.items()]
        own = [p for p in signature.parameters.values() if p.name != "zenoh"]

        @functools.wraps(fn)
        def command(**kwargs) -> None:
            f = {n: kwargs.pop(n) for n in ZENOH_FLAGS}
            listen, connect = (tuple(e for v in f[n] for e in parse_list(v)) if f[n] else None
                               for n in ("listen", "connect"))
            settings = ZenohSettings(f["zenoh_config"], f["mode"], listen, connect, f["lease_ms"])
            fn(zenoh=settings.with_defaults(**defaults), **kwargs)

        command.__signature__ = signature.replace(parameters=own + flags)
        return exit_codes()(command)

    return decorate


def zenoh_dict(settings: ZenohSettings) -> dict:
    """The Zenoh settings a session would open with (after the file, the defaults and the flags)."""
    conf = settings.build()
    read = lambda key: json.loads(conf.get_json(key))  # noqa: E731
    return {
        "config_file": None if settings.config_file is None else str(settings.config_file),
        "mode": read("mode"),
        "listen": read("listen/endpoints"),
        "connect": read("connect/endpoints"),
        "lease_ms": read("transport/link/tx/lease"),
    }


def print_config(command: str, config: dict, zenoh: ZenohSettings, **extra: dict) -> None:
    typer.echo(json.dumps({command: config, **extra, "zenoh": zenoh_dict(zenoh)}, indent=2))


def _logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s: %(message)s",
    )


def _agent_command(kind: str, endpoint: str, doc: str) -> None:
    """``celebi-agent robot`` and ``celebi-agent camera``: one command, two kinds of hardware."""

    @app.command(kind, help=doc)
    @zenoh_command(listen=(endpoint,))
    def serve(
        zenoh: ZenohSettings,
        sim: Annotated[
            bool, typer.Option("--sim", help="Simulated hardware (sim_mocks) on a world simulation.")
        ] = False,
        config: Annotated[Path | None, typer.Option(
            "--config", help="The agent's TOML (default: agents/devices/defaults/robot.toml or camera.toml).")
        ] = None,
        prefix: Annotated[str | None, typer.Option(
            "--prefix", help="Key-expression prefix of the cell (replaces the TOML's).")] = None,
        cell: Annotated[str | None, typer.Option(
            "--cell", help="Cell: a packaged name or a cell TOML (replaces the hardware file's).")] = None,
        show: PrintConfig = False,
        insecure: Annotated[bool, typer.Option(
            "--insecure", help="Allow listening off this machine without TLS (anyone on the network could "
                               "command the agent).")] = False,
        verbose: Verbose = False,
        exit_with_parent: Annotated[
            bool, typer.Option("--exit-with-parent", help="Stop when the process that started this one ends.")
        ] = False,
    ) -> None:
        from agents.devices.config import load_agent_config

        agent = load_agent_config(kind, config, sim, prefix=prefix, cell=cell)
        if show:
            hardware = agent.hardware().model_dump(mode="json")
            print_config(kind, agent.model_dump(mode="json"), zenoh, hardware=hardware)
            return
        from agents.devices.serve import run_agent

        _logging(verbose)
        run_agent(kind, agent, zenoh, exit_with_parent, insecure)


_agent_command("robot", ROBOT_ENDPOINT, "Serve the robot: execute, stop, status, joint states, progress.")
_agent_command("camera", CAMERA_ENDPOINT, "Serve the camera: captures (point cloud + height map), preview.")


@app.command()
@zenoh_command(**CLIENT_DEFAULTS)
def execute(
    zenoh: ZenohSettings,
    theta: Annotated[str, typer.Option("--theta", help="Comma-separated Θ in [-1, 1]: --theta=0,-0.5,0,0,0")],
    task: Annotated[
        str | None, typer.Option("--task", help="Task whose target and grid measure the result (loss).")
    ] = None,
    skill: Annotated[
        str | None,
        typer.Option("--skill", help="Or a bare skill (excavate, level): features only, no target, no loss."),
    ] = None,
    cell: Annotated[
        str | None, typer.Option("--cell", help="With --skill: the cell (name or TOML) the agents run.")
    ] = None,
    record: Annotated[
        Path | None, typer.Option("--record", help="Write a rosbag2 (MCAP) of everything here.")
    ] = None,
    dry_run: Annotated[bool, typer.Option(
        "--dry-run", help="The robot plans Θ's path, checks it and publishes the trajectory, and does not "
                          "move; no capture.")] = False,
    out: Annotated[
        Path | None, typer.Option("--out", help="Report folder (default: a new runs/execute-<task>-<time>).")
    ] = None,
    prefix: Prefix = DEFAULT_PREFIX,
    wait_s: WaitS = 10.0,
    show: PrintConfig = False,
) -> None:
    """Execute a skill at Θ on the robot, capture, and report loss and features (against a task's target),
    or the features of a bare skill against the surface before it."""
    import numpy as np

    values = np.array(parse_floats(theta, "--theta"))
    if show:
        name = task if task is not None else skill
        print_config("execute", {
            "theta": values.tolist(), "task": task, "skill": skill, "cell": cell, "prefix": prefix,
            "out": str(out) if out is not None else f"{RUNS_DIR}/execute-{name}-<date>-<time>",
            "record": None if record is None else str(record), "wait_s": wait_s}, zenoh)
        return
    from agents.execute import execute_and_measure

    _logging(False)
    report = execute_and_measure(
        zenoh,
        prefix,
        values,
        task_name=task,
        skill_name=skill,
        cell=cell,
        out=out,
        record=record,
        wait_s=wait_s,
        echo=typer.echo,
        dry_run=dry_run,
    )
    typer.echo(f"wrote {report}")


@app.command()
@zenoh_command(**CLIENT_DEFAULTS)
def loop(
    zenoh: ZenohSettings,
    task: Annotated[str, typer.Option("--task", help="Excavation task (excavate-1 … excavate-4).")],
    rounds: Annotated[int, typer.Option("--rounds", min=1, help="Excavation rounds.")] = 2,
    config: Annotated[
        Path | None, typer.Option("--config", help="Loop TOML (model, optimiser, levelling).")
    ] = None,
    method: Annotated[
        str | None,
        typer.Option("--method", help="causal, rmsprop-0.1, rmsprop-0.01 or cma-es (default: the config's)."),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Report folder (default: a new runs/loop-<task>-<time>).")
    ] = None,
    cell: Annotated[str | None, typer.Option(
        "--cell", help="The cell the agents run (a packaged name or a cell TOML, e.g. the calibration file; "
                       "default: the config's).")] = None,
    prefix: Prefix = DEFAULT_PREFIX,
    wait_s: WaitS = 10.0,
    show: PrintConfig = False,
) -> None:
    """Optimise in the simulator, execute, measure, restart the model from the measurement; then level."""
    from agents.loop import load_loop_config, run_loop

    loop_config = load_loop_config(config)
    if method is not None:
        loop_config = loop_config.replace(method=method)
    if cell is not None:
        loop_config = loop_config.replace(cell=cell)
    if show:
        print_config("loop", {
            "task": task, "rounds": rounds, "prefix": prefix,
            "out": str(out) if out is not None else f"{RUNS_DIR}/loop-{task}-<date>-<time>", "wait_s": wait_s,
            "config": loop_config.model_dump(mode="json")}, zenoh)
        return
    _logging(False)
    typer.echo(f"wrote {run_loop(zenoh, prefix, task, rounds, loop_config, out=out, wait_s=wait_s)}")


@app.command()
@exit_codes()
def demo(
    out: Annotated[Path, typer.Option("--out", help="Report folder.")] = RUNS_DIR / "demo",
    task: Annotated[str, typer.Option("--task")] = "excavate-1",
    rounds: Annotated[int, typer.Option("--rounds", min=1)] = 1,
    method: Annotated[
        str | None, typer.Option("--method", help="The loop's optimiser (causal estimates causal maps first; "
                                                  "default: causal, or --loop-config's).")
    ] = None,
    calibrate: Annotated[bool, typer.Option(
        "--calibrate/--no-calibrate", help="Calibrate the simulated cell (hand-eye, container) before the "
                                           "loop; without it the loop runs on the nominal frames.")] = True,
    loop_config: Annotated[Path | None, typer.Option(
        "--loop-config", help="A loop TOML run as it is (default: the packaged one with the demo's method, "
                              "2 rollouts a round and one levelling round).")] = None,
) -> None:
    """Start a simulated robot agent and camera agent as processes, calibrate the cell, run the loop end to
    end, stop them."""
    from agents.demo import run_demo

    _logging(False)
    run_demo(out, task, rounds, echo=typer.echo, method=method, calibrate=calibrate, loop_config=loop_config)


@app.command()
@zenoh_command(**CLIENT_DEFAULTS)
def stop(
    zenoh: ZenohSettings,
    reason: Annotated[str, typer.Option("--reason", help="Logged by the robot agent.")
                      ] = "stop from the command line",
    prefix: Prefix = DEFAULT_PREFIX,
    wait_s: WaitS = 5.0,
) -> None:
    """Stop the robot now (whoever runs it: any client may stop it) and print its status after."""
    from agents.transport.client import CelebiClient

    with CelebiClient(zenoh, prefix) as client:
        client.wait_for(("robot",), timeout_s=wait_s)
        typer.echo(_status_line(client.stop(reason=reason)))


@app.command()
@zenoh_command(**CLIENT_DEFAULTS)
def status(
    zenoh: ZenohSettings,
    prefix: Prefix = DEFAULT_PREFIX,
    wait_s: WaitS = 5.0,
) -> None:
    """Which agents are alive, and the robot's status (connected, ready, executing, stops, owner, joints)."""
    from agents.transport.client import CelebiClient

    with CelebiClient(zenoh, prefix) as client:
        client.wait_for(("robot",), timeout_s=wait_s)
        alive = sorted(client.agents())
        typer.echo(f"agents alive: {', '.join(alive)}")
        typer.echo(_status_line(client.robot_status()))
        cells = client.cells(kinds=tuple(alive))
        for kind, c in cells.items():
            calibrated = ", ".join(f"{k} {d}" for k, d in sorted(c["calibrated"].items()))
            calibrated = calibrated or "nothing calibrated"
            typer.echo(f"{kind} agent's cell: {c['digest']} ({calibrated})")
        if len({c["digest"] for c in cells.values()}) > 1:
            typer.echo("warning: the agents run different cells: start both on the same cell file (--cell)")


def _status_line(st) -> str:
    q = ", ".join(f"{v:.4f}" for v in st.q)
    flags = [name for name in ("connected", "ready", "executing", "protective_stop", "emergency_stop")
             if getattr(st, name)]
    owner = f"; held by {st.owner} ({st.owner_lease_left_s:.0f} s left)" if st.owner else ""
    running = f"; running {st.request_id}" if st.executing and st.request_id else ""
    return f"robot: {' '.join(flags) or 'not connected'}{running}{owner}; q = [{q}] rad; {st.detail}"


credentials_app = typer.Typer(help="A secure cell's identities: certificates and Zenoh configurations.",
                               no_args_is_help=True)
app.add_typer(credentials_app, name="credentials")


@credentials_app.command("generate")
@exit_codes()
def credentials_generate(
    out: Annotated[Path, typer.Argument(help="Folder for credentials/ (CA, keys, certificates) and json5s.")],
    prefix: Prefix = DEFAULT_PREFIX,
    robot_endpoint: Annotated[str, typer.Option(
        "--robot-endpoint", help="The robot agent's tls/<host>:<port>.")] = "tls/localhost:7447",
    camera_endpoint: Annotated[str, typer.Option(
        "--camera-endpoint", help="The camera agent's tls/<host>:<port>.")] = "tls/localhost:7448",
    clients: Annotated[str, typer.Option(
        "--clients", help="Authorised clients (may command), comma-separated.")] = "coordinator",
    observers: Annotated[str, typer.Option(
        "--observers", help="Observers (may read, never command), comma-separated.")] = "",
    hosts: Annotated[str, typer.Option(
        "--hosts", help="Names and addresses the agents are reached by (certificate SANs), comma-separated.")
    ] = "localhost,127.0.0.1",
    days: Annotated[int, typer.Option("--days", help="Validity of the certificates, days.")] = 365,
) -> None:
    """Generate a cell's CA, one key pair per identity and one Zenoh json5 per identity (mutual TLS,
    access control): run each process with its file (`--zenoh-config OUT/<identity>.json5`)."""
    from agents.transport.security import cell_configs, generate_credentials

    who = {"clients": tuple(parse_list(clients)), "observers": tuple(parse_list(observers))}
    if not who["clients"]:
        raise ConfigError("--clients must name at least one authorised client")
    generate_credentials(out / "credentials", who["clients"], who["observers"],
                         tuple(parse_list(hosts)), days)
    paths = cell_configs(out / "credentials", out, prefix, robot_endpoint, camera_endpoint, who["clients"],
                         who["observers"])
    for identity, path in paths.items():
        typer.echo(f"{identity}: --zenoh-config {path}")
    typer.echo(f"private keys in {out / 'credentials'} (mode 0600): copy each only to its process's machine")


calibrate_app = typer.Typer(
    help="Measure the cell's frames through its agents into one calibration file (a cell TOML): the "
         "camera mount (hand-eye), the container frame (container), the shovel's TCP (tcp), the soil from "
         "recordings (soil); print the board (board).",
    no_args_is_help=True)
app.add_typer(calibrate_app, name="calibrate")
CalibrationCell = Annotated[str, typer.Option(
    "--cell", help="The cell the agents run: a packaged name or a cell TOML (a TOML is also the default "
                   "--file).")]
CalibrationFile = Annotated[Path | None, typer.Option(
    "--file", help="The calibration file to write (a cell TOML; each calibration adds its frame). Default: "
                   "the --cell TOML, else calibrated-cell.toml.")]
ReportOut = Annotated[Path | None, typer.Option(
    "--out", help="Report folder (default: a new runs/calibrate-<kind>-<time>).")]


def _calibration_run(kind: str, zenoh: ZenohSettings, prefix: str, cell: str, file: Path | None,
                     out: Path | None, wait_s: float):
    from agents.calibrate import CalibrationRun
    from celebi.report import new_run_folder

    if file is None:
        file = Path(cell) if cell.endswith(".toml") else Path("calibrated-cell.toml")
    _logging(False)
    return CalibrationRun(zenoh, prefix, cell, file, out if out is not None else new_run_folder(
        f"calibrate-{kind}"), wait_s, typer.echo)


@calibrate_app.command("hand-eye")
@zenoh_command(**CLIENT_DEFAULTS)
def calibrate_hand_eye(
    zenoh: ZenohSettings,
    cell: CalibrationCell = "default",
    file: CalibrationFile = None,
    views: Annotated[int, typer.Option("--views", min=3, max=12, help="Poses of the plan.")] = 12,
    out: ReportOut = None,
    prefix: Prefix = DEFAULT_PREFIX,
    wait_s: WaitS = 10.0,
) -> None:
    """Eye-to-hand: the robot shows the tool's ChArUco board to the camera from a pose plan; the camera
    mount and the board's mount are solved (OpenCV's five methods compared, refined, bad views dropped)
    and written only if every check passes (else exit 1 naming the check)."""
    from agents.calibrate import run_hand_eye

    run_hand_eye(_calibration_run("hand-eye", zenoh, prefix, cell, file, out, wait_s), views)


@calibrate_app.command("container")
@zenoh_command(**CLIENT_DEFAULTS)
def calibrate_container(
    zenoh: ZenohSettings,
    cell: CalibrationCell = "default",
    file: CalibrationFile = None,
    surface_height: Annotated[float | None, typer.Option(
        "--surface-height", min=0.0, max=1.0,
        help="The soil's height over the floor (m), used only where the rim is not in view (0: empty).")
    ] = None,
    nominal_camera: Annotated[bool, typer.Option(
        "--nominal-camera", help="Allow a camera mount that hand-eye calibration has not measured.")] = False,
    out: ReportOut = None,
    prefix: Prefix = DEFAULT_PREFIX,
    wait_s: WaitS = 10.0,
) -> None:
    """The container frame (and so the height-map grid) from one cloud of the flat-filled or empty
    container: RANSAC plane, inner rectangle, floor from the rim; written only if every check passes."""
    from agents.calibrate import run_container
    from calibration import ContainerSettings

    run = _calibration_run("container", zenoh, prefix, cell, file, out, wait_s)
    run_container(run, ContainerSettings(surface_height_m=surface_height), nominal_camera)


@calibrate_app.command("tcp")
@zenoh_command(**CLIENT_DEFAULTS)
def calibrate_tcp(
    zenoh: ZenohSettings,
    cell: CalibrationCell = "default",
    file: CalibrationFile = None,
    planned: Annotated[bool, typer.Option(
        "--planned", help="The robot pivots about its own TCP (a check of it; a simulated cell) instead of "
                          "the operator jogging the tip onto a pointer.")] = False,
    poses: Annotated[int, typer.Option("--poses", min=4, max=24, help="Poses about the point.")] = 6,
    out: ReportOut = None,
    prefix: Prefix = DEFAULT_PREFIX,
    wait_s: WaitS = 10.0,
) -> None:
    """The shovel's TCP by the pivot method (the tip on one point from several orientations), checked
    against the CAD flange_T_tool; written only if every check passes."""
    from agents.calibrate import run_tcp

    run_tcp(_calibration_run("tcp", zenoh, prefix, cell, file, out, wait_s), planned, poses)


@calibrate_app.command("soil")
@exit_codes()
def calibrate_soil(
    bags: Annotated[list[str], typer.Option(
        "--bags", help="Recordings (rosbag2 folders of celebi-agent execute --record or the loop's rounds), "
                       "comma-separated (the flag may repeat).")],
    cell: CalibrationCell = "default",
    file: CalibrationFile = None,
    task: Annotated[str | None, typer.Option(
        "--task", help="The task whose grid and scene the maps were read on (default: the cell's 5 mm grid, "
                       "the default scene).")] = None,
    scene: Annotated[Path | None, typer.Option(
        "--scene", help="The model's scene TOML (default: the task's, else the default scene); the cell's "
                        "soil so far is laid over it as the fit's start.")] = None,
    before: Annotated[Path | None, typer.Option(
        "--before", help="The soil before the first execution (.npy) when the bag has no capture before "
                         "it (a loop round's bag: the previous round's measured.npy).")] = None,
    parameters: Annotated[str | None, typer.Option(
        help="Parameters to fit, comma-separated (default: friction_angle_deg,tool_friction,wall_friction,"
             "floor_friction; also youngs_modulus, density).")] = None,
    iterations: Annotated[int, typer.Option(help="Gradient steps of the fit.")] = 15,
    samplings: IdentifySamplingsOption = IDENTIFY_SAMPLINGS,
    gradient_samplings: IdentifyGradientSamplingsOption = None,
    profile_points: Annotated[int, typer.Option(
        help="Points of each parameter's loss profile (>= 3: they decide what is determined).")] = 5,
    out: ReportOut = None,
    arch: ArchOption = "auto",
    precision: PrecisionOption = "f32",
    deterministic: DeterministicOption = False,
) -> None:
    """Identify the soil from recorded executions (offline) by gradient descent through the simulator;
    the determined parameters go into the calibration file's soil table (the loop's model takes them),
    only if the fit beats its noise (else exit 1 naming the check)."""
    import numpy as np

    from agents.calibrate_soil import run_soil
    from celebi.identify.cli import config_from_options

    config = config_from_options(parameters, iterations, 0.1, samplings, profile_points, 0.02, 0,
                                 gradient_samplings=gradient_samplings)
    runtime = runtime_options(arch, precision, deterministic)
    soil_before = None
    if before is not None:
        if not before.is_file():
            raise ConfigError(f"--before: no such file {before}")
        soil_before = np.load(before)
    run = _calibration_run("soil", ZenohSettings(), DEFAULT_PREFIX, cell, file, out, 0.0)
    run_soil(run, [Path(b) for b in parse_list(",".join(bags))], config, task, soil_before, scene,
             runtime=runtime)


@calibrate_app.command("board")
@exit_codes()
def calibrate_board(
    out: Annotated[Path, typer.Argument(help="The PNG to print.")] = Path("charuco-board.png"),
    cell: CalibrationCell = "default",
    dpi: Annotated[float, typer.Option("--dpi", min=72.0, max=2400.0, help="The printer's resolution.")
                   ] = 600.0,
) -> None:
    """Write the cell's ChArUco board as a PNG to print at 100 % (its DPI is in the file)."""
    from PIL import Image

    from celebi.cell import load_cell
    from hw.charuco import board_image, print_scale_note

    board = load_cell(cell).board
    image = board_image(board, dpi / 0.0254)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(out, dpi=(dpi, dpi))
    w, h = board.size_m
    plate_mm = [(x + 2 * board.margin_m) * 1e3 for x in (w, h)]
    typer.echo(f"wrote {out}: {board.squares_x}×{board.squares_y} squares, {plate_mm[0]:.0f} × "
               f"{plate_mm[1]:.0f} mm with its margin; {print_scale_note(board, dpi)}")


bag_app = typer.Typer(help="Recordings (rosbag2, MCAP).", no_args_is_help=True)
app.add_typer(bag_app, name="bag")


@bag_app.command("repair")
@exit_codes()
def bag_repair(
    bag: Annotated[Path, typer.Argument(help="The bag folder of a recorder that was killed.")],
    out: Annotated[Path | None, typer.Option("--out", help="Where to (default <bag>-repaired).")] = None,
) -> None:
    """Recover every message of the complete chunks of a bag whose recorder was killed, as a closed bag
    that rosbags and `ros2 bag` read (the damaged bag is left as it is)."""
    from agents.transport.bag_repair import repair_bag

    report = repair_bag(bag, out)
    typer.echo(f"recovered {report.messages} messages into {report.out}"
               + (f" (the damaged file ended: {report.stopped_at})" if report.stopped_at else ""))
    for topic, n in sorted(report.counts.items()):
        typer.echo(f"  {topic}: {n}")


def main() -> None:
    import zenoh

    zenoh.try_init_log_from_env()  # RUST_LOG=zenoh=info shows links, leases, routing
    app()


if __name__ == "__main__":
    main()
