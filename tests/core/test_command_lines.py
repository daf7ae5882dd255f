"""The two command trees (`celebi`, `celebi-agent`) agree, as a user meets them: one error mapping,
--version, noun-then-verb words, one list syntax, one default profile, --config as the command's own
TOML, --prefix and --print-config on the agents, results under runs/ unless --out says otherwise."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from importlib.metadata import entry_points
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from agents.cli import app as agent_app
from agents.transport.errors import AgentMissingError, RequestRefusedError
from celebi import __version__
from celebi.cli import COMMANDS, DEFAULT_PROFILE, ENTRY_POINT_GROUP, app, command_names, load_command
from celebi.errors import ConfigError, exit_codes


def run(tree: typer.Typer, *args: str):
    return CliRunner().invoke(tree, list(args))


def leaves(command, path: tuple[str, ...] = ()):
    """(words, command) of every runnable command under ``command`` (a group that runs without a
    subcommand, like ``celebi experiment``, is one too)."""
    if hasattr(command, "commands"):  # a group
        if getattr(command, "invoke_without_command", False):
            yield path, command
        for name, sub in command.commands.items():
            yield from leaves(sub, (*path, name))
    else:
        yield path, command


def every_command():
    """Every command of both trees, named as a user types it."""
    for name in command_names():
        for words, command in leaves(load_command(name), (name,)):
            yield ("celebi", *words), command
    for words, command in leaves(typer.main.get_command(agent_app)):
        yield ("celebi-agent", *words), command


def option(command, flag: str):
    return next((p for p in command.params if flag in p.opts), None)


COMMANDS_BY_NAME = {" ".join(words): command for words, command in every_command()}


# ---------------------------------------------------------------------------- one mapping of errors


def test_every_command_of_both_trees_maps_its_errors_through_the_one_mapping():
    unmapped = [n for n, c in COMMANDS_BY_NAME.items() if not getattr(c.callback, "maps_errors", False)]
    assert unmapped == []
    assert {"celebi rollout", "celebi sim bench", "celebi hw plan", "celebi-agent robot",
            "celebi-agent demo"} <= set(COMMANDS_BY_NAME)


def test_an_error_exits_with_its_own_code_and_one_line_on_stderr_other_exceptions_pass():
    class Stopped(Exception):
        exit_code = 9

    ack = type("Ack", (), {"REFUSAL_BUSY": 1, "refusal": 1, "request_id": "r1", "reason": "owned by another"})
    raised = {
        "bad": ConfigError("--x must be 1 or 2, got 3"),
        "missing": AgentMissingError("no robot agent under celebi/lab"),
        "busy": RequestRefusedError(ack()),
        "other": Stopped("stopped by the operator"),
        "bug": KeyError("a bug"),
    }
    tree = typer.Typer()

    @tree.command()
    @exit_codes()
    def fail(what: str) -> None:
        if what == "fine":
            raise typer.Exit(0)  # click's own exits are click's
        raise raised[what]

    @tree.command()
    def spare() -> None:
        """(a second command, so that `fail` is a subcommand)"""

    codes = {what: run(tree, "fail", what) for what in [*raised, "fine"]}
    assert {w: r.exit_code for w, r in codes.items()} == {
        "bad": 2, "missing": 3, "busy": 4, "other": 9, "bug": 1, "fine": 0}
    assert codes["bad"].stderr == "error: --x must be 1 or 2, got 3\n" and codes["bad"].stdout == ""
    assert codes["busy"].stderr.startswith("error: request r1 refused (busy)")
    assert isinstance(codes["bug"].exception, KeyError) and "error:" not in codes["bug"].stderr


def test_bad_input_to_a_celebi_and_a_celebi_agent_command_is_error_on_stderr_and_status_2(tmp_path):
    core = run(app, "experiment", "--seeds", "a-b", "--out", str(tmp_path / "exp"))
    agent = run(agent_app, "execute", "--task", "excavate-1", "--theta=0,x,0,0,0")
    for result, message in ((core, "--seeds must be like '0-4'"), (agent, "--theta entry 1 is not a number")):
        assert result.exit_code == 2, result.output
        assert result.stderr.startswith("error: ") and message in result.stderr and result.stdout == ""


# ---------------------------------------------------------------------------- --version, words, hw


def test_both_trees_print_their_version():
    assert run(app, "--version").stdout == f"celebi {__version__}\n"
    assert run(agent_app, "--version").stdout == f"celebi-agent {__version__}\n"
    installed = subprocess.run([sys.executable, "-m", "agents.cli", "--version"], capture_output=True,
                               text=True, timeout=60)
    assert installed.returncode == 0 and installed.stdout == f"celebi-agent {__version__}\n"


def test_hw_is_registered_through_the_entry_point_group_not_named_by_the_core():
    assert "hw" not in COMMANDS
    assert {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}["hw"] == "hw.cli:hw_app"
    listing = run(app, "--help")
    assert listing.exit_code == 0
    assert "hw" in listing.stdout and "Hardware: plan a waypoint path for the UR5e" in listing.stdout
    group = run(app, "hw", "--help")
    assert group.exit_code == 0 and all(w in group.stdout for w in ("plan", "urdf", "bench"))


def test_benchmarks_go_noun_then_verb_and_the_old_order_is_gone():
    for words in (["sim", "bench"], ["perception", "bench"], ["hw", "bench"]):
        assert run(app, *words, "--help").exit_code == 0, words
    for old in (["bench", "sim"], ["bench", "heightmap"]):
        result = run(app, *old)
        assert result.exit_code == 2 and "No such command 'bench'" in result.stderr
    assert [n for n in COMMANDS_BY_NAME if n.split()[1:2] == ["bench"]] == []


# ---------------------------------------------------------------------------- flags that mean one thing


def test_config_is_the_commands_own_toml_and_the_hardware_file_has_its_own_flag():
    with_config = {n for n, c in COMMANDS_BY_NAME.items() if option(c, "--config")}
    assert with_config == {"celebi-agent robot", "celebi-agent camera", "celebi-agent loop"}
    assert "agent's TOML" in option(COMMANDS_BY_NAME["celebi-agent robot"], "--config").help
    assert "Loop TOML" in option(COMMANDS_BY_NAME["celebi-agent loop"], "--config").help
    assert {n for n, c in COMMANDS_BY_NAME.items() if option(c, "--hardware")} == {
        "celebi hw plan", "celebi hw bench"}


def test_cell_is_taken_wherever_no_task_names_the_cell():
    with_cell = {n for n, c in COMMANDS_BY_NAME.items() if option(c, "--cell")}
    calibrations = {f"celebi-agent calibrate {c}" for c in ("hand-eye", "container", "tcp", "board", "soil")}
    # the loop names a task, whose scene's cell is nominal: --cell is the cell the agents run (calibrated)
    assert with_cell == {"celebi hw plan", "celebi hw bench", "celebi-agent robot", "celebi-agent camera",
                         "celebi-agent execute", "celebi-agent loop", *calibrations}


def test_every_profile_flag_has_the_one_default_and_says_it():
    profiles = {n: option(c, "--profile") for n, c in COMMANDS_BY_NAME.items() if option(c, "--profile")}
    assert set(profiles) >= {"celebi causal", "celebi optimise", "celebi experiment", "celebi gradcheck",
                             "celebi gradient-report"}
    for name, flag in profiles.items():
        assert flag.default == DEFAULT_PROFILE == "default", name
        assert f"(default: {DEFAULT_PROFILE})" in flag.help, name


def test_prefix_is_on_every_agent_command_that_talks_to_a_cell():
    for name in ("robot", "camera", "execute", "loop", "stop", "status", "calibrate hand-eye",
                 "calibrate container", "calibrate tcp"):
        assert option(COMMANDS_BY_NAME[f"celebi-agent {name}"], "--prefix"), name


def test_results_go_under_runs_unless_out_names_a_folder():
    defaults = {n: option(c, "--out").default for n, c in COMMANDS_BY_NAME.items() if option(c, "--out")}
    assert len(defaults) >= 8
    for name, default in defaults.items():
        assert default is None or Path(default).parts[0] == "runs", (name, default)


# ---------------------------------------------------------------------------- one list syntax


def test_q_current_takes_six_comma_separated_values_and_names_the_count(tmp_path):
    from hw.example_paths import excavation_path

    path = tmp_path / "excavate.json"
    excavation_path().save(path)
    five = run(app, "hw", "plan", str(path), "--q-current=0.3,-1.4,-2.0,-1.3,1.57")
    assert five.exit_code == 2 and five.stdout == ""
    assert five.stderr.startswith("error: --q-current takes 6 comma-separated numbers")
    assert "got 5" in five.stderr
    spaced = run(app, "hw", "plan", str(path), "--q-current", "0.3", "-1.4", "-2.0", "-1.3", "1.57", "-1.25")
    assert spaced.exit_code == 2 and "No such option: -1" in spaced.stderr  # the old, space-separated form
    leading_minus = run(app, "hw", "plan", str(path), "--q-current", "-0.3,-1.4,-2.0,-1.3,1.57,-1.25",
                        "--hardware", str(tmp_path / "missing.toml"))
    assert leading_minus.exit_code == 2 and "cannot read the inputs" in leading_minus.stderr  # q was read
    tcp = run(app, "hw", "urdf", str(tmp_path / "u.urdf"), "--tcp=0,0,0.18")
    assert tcp.exit_code == 2 and "--tcp takes 6 comma-separated numbers" in tcp.stderr


def test_zenoh_endpoints_are_comma_separated_too():
    result = run(agent_app, "execute", "--theta=0,0,0,0,0", "--task", "excavate-1", "--print-config",
                 "-e", "tcp/127.0.0.1:7001,tcp/127.0.0.1:7002", "-e", "tcp/127.0.0.1:7003")
    assert result.exit_code == 0, result.output
    connect = json.loads(result.stdout)["zenoh"]["connect"]
    assert connect == ["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002", "tcp/127.0.0.1:7003"]


# ---------------------------------------------------------------------------- --print-config


@pytest.fixture
def nothing_starts(monkeypatch):
    """An agent that would start, or a Zenoh session that would open, fails the test."""
    import agents.devices.serve
    import agents.transport.zenoh_config as zenoh_config

    def refuse(*_, **__):
        raise AssertionError("--print-config started something")

    monkeypatch.setattr(agents.devices.serve, "run_agent", refuse)
    monkeypatch.setattr(zenoh_config.zenoh, "open", refuse)


@pytest.mark.parametrize("kind", ["robot", "camera"])
def test_print_config_of_an_agent_shows_the_prefix_and_endpoint_of_its_flags_and_starts_nothing(
        kind, nothing_starts):
    t0 = time.perf_counter()
    result = run(agent_app, kind, "--sim", "--prefix", "lab7/cell-b", "-l", "tcp/127.0.0.1:7990",
                 "--cell", "paper", "--print-config")
    assert result.exit_code == 0, result.output
    assert time.perf_counter() - t0 < 20
    shown = json.loads(result.stdout)
    assert shown[kind]["prefix"] == "lab7/cell-b" and shown[kind]["driver"] == "sim"
    assert shown[kind]["cell"] == "paper"
    assert shown["zenoh"]["listen"] == ["tcp/127.0.0.1:7990"] and shown["zenoh"]["mode"] == "peer"
    assert shown["zenoh"]["lease_ms"] == 5000
    assert "container" in shown["hardware"]["cell"]


def test_print_config_keeps_the_agent_tomls_prefix_without_the_flag(tmp_path, nothing_starts):
    toml = tmp_path / "robot.toml"
    toml.write_text('prefix = "from/the-file"\ndriver = "sim"\n')
    shown = json.loads(run(agent_app, "robot", "--config", str(toml), "--print-config").stdout)
    assert shown["robot"]["prefix"] == "from/the-file"
    assert shown["zenoh"]["listen"] == ["tcp/127.0.0.1:7447"]  # the robot's default endpoint
    bad = run(agent_app, "robot", "--config", str(toml), "--prefix", "celebi/*", "--print-config")
    assert bad.exit_code == 2 and bad.stderr.startswith("error: cell prefix must be")


def test_print_config_of_the_loop_shows_the_merged_loop_toml(tmp_path, nothing_starts):
    toml = tmp_path / "loop.toml"
    toml.write_text("level_rounds = 3\n")
    result = run(agent_app, "loop", "--task", "excavate-1", "--config", str(toml), "--method", "cma-es",
                 "--prefix", "lab7/cell-b", "--print-config")
    assert result.exit_code == 0, result.output
    shown = json.loads(result.stdout)["loop"]
    assert shown["prefix"] == "lab7/cell-b" and shown["out"].startswith("runs/loop-excavate-1-")
    assert shown["config"]["level_rounds"] == 3 and shown["config"]["method"] == "cma-es"


def test_an_agents_cell_flag_is_read_before_anything_starts(tmp_path, nothing_starts):
    cell = tmp_path / "cell.toml"
    cell.write_text("[shovel]\nblade_width = 'wide'\n")
    bad = run(agent_app, "camera", "--sim", "--cell", str(cell), "--print-config")
    assert bad.exit_code == 2 and bad.stderr.startswith("error: ") and "shovel.blade_width" in bad.stderr
    unknown = run(agent_app, "robot", "--sim", "--cell", "moon-base", "--print-config")
    assert unknown.exit_code == 2 and "unknown cell 'moon-base'" in unknown.stderr


def test_a_seed_list_takes_ranges_and_numbers_together_and_names_a_bad_one():
    from celebi.errors import ConfigError
    from celebi.experiments.cli import _int_list

    assert _int_list("0-4,15-17", "--seeds") == [0, 1, 2, 3, 4, 15, 16, 17]
    assert _int_list("3, 1,3", "--seeds") == [3, 1] and _int_list("", "--held-out", allow_empty=True) == []
    for bad in ("4-0", "-1", "a", "1-2-3", ""):
        with pytest.raises(ConfigError, match="--seeds must"):
            _int_list(bad, "--seeds")
