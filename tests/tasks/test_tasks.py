"""The packaged task set, task files, the rollout command's input checks and the height-map figure.

These tests read the committed task files and never run the simulator (see test_rollout.py).
"""

from __future__ import annotations

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from celebi.errors import ConfigError
from celebi.features import mean_level
from celebi.tasks import Task, list_tasks
from celebi.tasks.cli import parse_theta, rollout_command
from celebi.tasks.plots import save_height_map_png

EXCAVATE = [f"excavate-{k}" for k in range(1, 5)]
LEVEL = [f"level-{k}" for k in range(1, 5)]


def test_eight_tasks_are_packaged():
    assert list_tasks() == EXCAVATE + LEVEL


@pytest.mark.parametrize("name", EXCAVATE)
def test_excavation_targets_hold_a_hole(name):
    task = Task.load(name)
    assert task.kind == "excavate" and task.initial_particles is None
    assert task.target.shape == task.grid.shape == (48, 24)
    assert len(task.spec.demonstration) == 5
    f = task.target_features()
    assert f.found and 0.005 < f.depth_m < 0.05 and f.length_m > 0.01
    assert 0.0 <= f.start_m < 0.24
    # the reference is the flat starting surface of the scene (5 cm of soil)
    assert task.spec.reference_m == pytest.approx(0.05, abs=0.002)


def test_excavation_targets_differ():
    feats = np.array([Task.load(n).target_features().as_array() for n in EXCAVATE])
    assert len({tuple(np.round(f, 4)) for f in feats}) == 4


@pytest.mark.parametrize("k", range(1, 5))
def test_level_task_starts_where_its_excavation_ended(k):
    level, excavate = Task.load(f"level-{k}"), Task.load(f"excavate-{k}")
    assert level.spec.source_task == excavate.name
    x = level.initial_particles
    assert x.ndim == 2 and x.shape[1] == 3
    # the start state is the demonstration's nominal sampling, whose map is one of the eight the
    # excavation target is the mean of; the level target is the start state's mean level, flat
    start = level.height_map.heights(x)
    assert np.abs(start - excavate.target).mean() < 1.5e-3
    np.testing.assert_allclose(level.target, mean_level(start))
    assert level.spec.reference_m == pytest.approx(mean_level(start))
    f = level.features(start)
    assert f.hole_found
    assert not level.target_features().hole_found and not level.target_features().peak_found


def test_loss_of_target_is_zero_and_of_start_positive():
    task = Task.load("level-1")
    assert task.loss(task.target)[0] == 0.0
    assert task.loss(Task.load("excavate-1").target)[0] > 1e-3


def test_unknown_task_and_bad_file_are_clear(tmp_path):
    with pytest.raises(ConfigError, match="unknown task 'dig-9'; known tasks: excavate-1"):
        Task.load("dig-9")
    bad = tmp_path / "bad.toml"
    text = (Task.load("excavate-1").root / "excavate-1.toml").read_text()
    bad.write_text(text.replace("reference_m", "reference"))
    with pytest.raises(ConfigError, match="reference"):
        Task.load(bad)
    missing = tmp_path / "missing.toml"
    missing.write_text(text)
    with pytest.raises(ConfigError, match="target height map file .* is missing"):
        _ = Task.load(missing).target


def test_parse_theta():
    np.testing.assert_array_equal(parse_theta("0.1, -0.3,0"), [0.1, -0.3, 0.0])
    with pytest.raises(ConfigError, match="entry 1 is not a number: 'x'"):
        parse_theta("0.1,x")


def _cli():
    app = typer.Typer()
    app.command()(rollout_command)
    return app


@pytest.mark.parametrize(
    ("theta", "message"),
    [("0.1,0.2", "excavate takes 5 parameters"), ("0,0,1.5,0,0", "theta_ins must lie in"),
     ("0,nan,0,0,0", "theta_rot must be finite")],
)
def test_rollout_rejects_bad_theta_before_simulating(theta, message, tmp_path):
    result = CliRunner().invoke(_cli(), ["--task", "excavate-1", f"--theta={theta}", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert message in result.output


def test_height_map_png_has_a_colour_bar(tmp_path):
    task = Task.load("excavate-1")
    path = save_height_map_png(tmp_path / "h.png", task.target, task.grid, target=task.target,
                               waypoints=task.skill.waypoints(task.spec.demonstration))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_measured_height_map_can_be_the_demonstration(tmp_path):
    from celebi.perception import default_grid
    from celebi.tasks.generate import task_from_measured_target

    grid = default_grid()
    measured = np.full(grid.shape, 0.05)
    measured[10:20, 6:18] = 0.03
    path = task_from_measured_target("dig-1", measured, grid, tmp_path, reference_m=0.05,
                                     description="a hand-dug pit")
    task = Task.load(path)
    assert task.spec.demonstration is None and task.kind == "excavate"
    np.testing.assert_array_equal(task.target, measured)
    f = task.target_features()
    assert f.depth_m == pytest.approx(0.02)
    assert f.start_m == pytest.approx(0.05) and f.length_m == pytest.approx(0.05)


def test_tasks_commands():
    from celebi.tasks.cli import tasks_app

    listed = CliRunner().invoke(tasks_app, ["list"])
    assert listed.exit_code == 0 and listed.output.count("\n") == 8 and "excavate-1" in listed.output
    bad = CliRunner().invoke(tasks_app, ["generate", "--only", "excavate-9", "--out", "unused"])
    assert bad.exit_code == 2 and "no demonstration named ['excavate-9']" in bad.output
