"""Rollouts through the simulator on the tiny test profile (tests/experiments/tiny: dx 2 cm, ~360
particles, skills 2× faster than the defaults), whose tasks and kernels the experiment and
whole-skill gradient tests share.

Task generation, its determinism, a demonstration reproducing its target, the `celebi rollout`
command and a start from a reconstructed surface (dL/dΘ through a whole skill is checked against
finite differences in test_whole_skill_gradient.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from celebi.features import excavation_features
from celebi.perception import particles_from_height_map
from celebi.tasks import Task, expected_rollout, make_simulator, rollout
from celebi.tasks.cli import rollout_command
from celebi.tasks.generate import generate_tasks
from celebi.tasks.profiles import load_profile
from celebi.tasks.task import TARGET_SAMPLINGS

pytestmark = pytest.mark.slow
TINY = Path(__file__).parents[1] / "experiments" / "tiny" / "tiny.toml"


@pytest.fixture(scope="module")
def tiny_tasks():
    """The tiny profile's task folder (generated once per test run, with its merged scene and skills)."""
    return load_profile(TINY).ensure_tasks()


def _generate(out, inputs):
    return generate_tasks(out, scene=str(inputs / "scene.toml"), names=["excavate-1"],
                          excavate_config=inputs / "excavate_skill.toml",
                          level_config=inputs / "level_skill.toml")


def test_generation_is_deterministic(tiny_tasks, tmp_path):
    _generate(tmp_path, tiny_tasks)
    for name in ["excavate-1_target.npy", "excavate-1_end_particles.npy", "level-1_target.npy"]:
        np.testing.assert_array_equal(np.load(tmp_path / name), np.load(tiny_tasks / name))
    assert (tmp_path / "excavate-1.toml").read_text() == (tiny_tasks / "excavate-1.toml").read_text()


def test_demonstration_reproduces_its_target(tiny_tasks):
    """The target is the mean height map of the demonstration over the task's target draws: the
    expected rollout over those draws gives it back exactly; one sampling alone does not."""
    task = Task.load(tiny_tasks / "excavate-1.toml")
    sim = make_simulator(task, arch="cpu", deterministic=True)
    assert sim.n_particles < 2000 and task.spec.target_samplings == TARGET_SAMPLINGS > 1
    demo = expected_rollout(task, task.spec.demonstration, task.target_draws(), sim=sim)
    assert demo.loss == 0.0 and demo.features.found and demo.samplings == TARGET_SAMPLINGS
    assert 0 < demo.floor_m < demo.loss_spread_m * 10 + 1e-3
    one = rollout(task, task.spec.demonstration, sim=sim)      # the nominal sampling alone
    assert 0 < one.loss < 3e-3 and one.samplings == 1
    assert one.loss == pytest.approx(demo.sample_losses[0], abs=1e-12)   # draw 0 is the nominal start
    other = rollout(task, [0.5, -0.9, 0.5, 0.5, 0.5], sim=sim)
    assert other.loss > one.loss


def test_cli_writes_height_map_features_and_loss(tiny_tasks, tmp_path):
    app = typer.Typer()
    app.command()(rollout_command)
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["--task", str(tiny_tasks / "level-1.toml"), "--theta=0,-0.5,0.5,0",
                                      "--out", str(out), "--arch", "cpu", "--deterministic"])
    assert result.exit_code == 0, result.output
    for name in ["heights.npy", "heights.png", "features.json", "summary.json", "waypoints.json"]:
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    features = json.loads((out / "features.json").read_text())
    assert summary["loss_m"] > 0 and summary["task"] == "level-1"
    assert features["kind"] == "level" and "hole_area_m2" in features
    assert np.load(out / "heights.npy").shape == (48, 24)


def test_cli_reads_the_mean_of_k_draws_with_its_floor(tiny_tasks, tmp_path):
    app = typer.Typer()
    app.command()(rollout_command)
    out = tmp_path / "mean"
    result = CliRunner().invoke(app, ["--task", str(tiny_tasks / "excavate-1.toml"), "--theta=0,0,0,0,0",
                                      "--samplings", "2", "--out", str(out), "--arch", "cpu"])
    assert result.exit_code == 0, result.output
    assert "floor" in result.output and "2 draw(s)" in result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["samplings"] == 2 and summary["floor_m"] > 0 and summary["loss_spread_m"] >= 0
    bad = CliRunner().invoke(app, ["--task", str(tiny_tasks / "excavate-1.toml"), "--theta=0,0,0,0,0",
                                   "--samplings", "0"])
    assert bad.exit_code == 2 and "--samplings must lie in [1, 64]" in bad.output


def test_simulation_starts_from_a_reconstructed_surface(tiny_tasks):
    from celebi.sim import Simulator, load_scene

    task = Task.load(tiny_tasks / "excavate-1.toml")
    scene = load_scene(tiny_tasks / "scene.toml")
    x = particles_from_height_map(task.target, task.grid, dx=scene.grid.dx,
                                  particles_per_cell=scene.soil.particles_per_cell, seed=0)
    sim = Simulator(scene, particles=x, arch="cpu", deterministic=True)
    state = sim.run(np.zeros((5, 6)))          # the soil settles, the tool stays in the air
    heights = task.height_map.heights(state.x)
    assert excavation_features(heights, task.grid, task.spec.reference_m).found
    # the reconstruction reads the map back; after settling it is within a fifth of a spacing of it
    assert np.abs(heights - task.target).mean() < 0.2 * scene.lattice_spacing
