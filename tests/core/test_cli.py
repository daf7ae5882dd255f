"""`celebi` as a user runs it: one command tree, --version, no Taichi for commands that do not simulate."""

from __future__ import annotations

import subprocess
import sys

import pytest

from celebi import __version__
from celebi.cli import command_names, load_command


def celebi(*args: str) -> subprocess.CompletedProcess:
    code = (
        "import sys\n"
        "from celebi.cli import app\n"
        "try:\n"
        f"    app({list(args)!r})\n"
        "except SystemExit as e:\n"
        "    loaded = [m for m in ('taichi', 'celebi.sim.simulator') if m in sys.modules]\n"
        "    print('LOADED', loaded, file=sys.stderr)\n"
        "    raise\n"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args", [("--help",), ("hw", "--help"), ("hw", "plan", "--help"), ("--version",),
                                  ("sim", "--help"), ("perception", "bench", "--help")])
def test_commands_that_do_not_simulate_import_no_taichi(args):
    r = celebi(*args)
    assert r.returncode == 0, r.stderr
    assert "LOADED []" in r.stderr, r.stderr
    assert "[Taichi]" not in r.stdout + r.stderr


def test_help_lists_every_registered_command_and_version_prints_it():
    r = celebi("--help")
    assert {"sim", "perception", "hw"} <= set(command_names())  # hw: another package's, by entry point
    for name in command_names():
        assert name in r.stdout
    assert celebi("--version").stdout.strip() == f"celebi {__version__}"


def test_an_unknown_command_is_a_usage_error_on_stderr():
    r = celebi("simulate")
    assert r.returncode == 2 and "No such command 'simulate'" in r.stderr


@pytest.mark.parametrize("name", command_names())
def test_every_registered_command_loads(name):
    command = load_command(name)
    assert command.name == name and (command.help or command.short_help or command.callback)
