"""Rollouts through the simulator on a tiny scene (1 particle per cell, ~1,400 particles) with
skills 4× faster than the defaults (horizons of ~30–60 steps).

Task generation, the `celebi rollout` command and dL/dΘ end to end. Marked slow (a few seconds
per rollout on a 2-core CPU, one thread because the runs are deterministic).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from celebi.features import excavation_features
from celebi.perception import ParticleHeightMap, particles_from_height_map
from celebi.sim.config import DEFAULT_SCENE
from celebi.skills.config import DEFAULTS_DIR
from celebi.tasks import Task, make_simulator, rollout, rollout_with_grad
from celebi.tasks.cli import rollout_command
from celebi.tasks.generate import generate_tasks

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def tiny_tasks(tmp_path_factory):
    root = tmp_path_factory.mktemp("tasks")
    scene = root / "tiny.toml"
    scene.write_text(DEFAULT_SCENE.read_text().replace("particles_per_cell = 4", "particles_per_cell = 1"))
    for skill in ("excavate", "level"):
        text = (DEFAULTS_DIR / f"{skill}.toml").read_text()
        text = text.replace("translational_speed_mps = 0.1", "translational_speed_mps = 0.4")
        text = text.replace("rotational_speed_radps = 1.0", "rotational_speed_radps = 4.0")
        (root / f"{skill}.toml").write_text(text)
    _generate(root, root)
    return root


def _generate(out, inputs):
    return generate_tasks(out, scene=str(inputs / "tiny.toml"), names=["excavate-1"],
                          excavate_config=inputs / "excavate.toml", level_config=inputs / "level.toml")


def test_generation_is_deterministic(tiny_tasks, tmp_path):
    _generate(tmp_path, tiny_tasks)
    for name in ["excavate-1_target.npy", "excavate-1_end_particles.npy", "level-1_target.npy"]:
        np.testing.assert_array_equal(np.load(tmp_path / name), np.load(tiny_tasks / name))
    assert (tmp_path / "excavate-1.toml").read_text() == (tiny_tasks / "excavate-1.toml").read_text()


def test_demonstration_reproduces_its_target(tiny_tasks):
    task = Task.load(tiny_tasks / "excavate-1.toml")
    sim = make_simulator(task, arch="cpu", deterministic=True)
    assert sim.n_particles < 2000
    demo = rollout(task, task.spec.demonstration, sim=sim)
    assert demo.loss == 0.0 and demo.features.found
    other = rollout(task, [0.5, -0.9, 0.5, 0.5, 0.5], sim=sim)
    assert other.loss > 1e-3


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


def test_simulation_starts_from_a_reconstructed_surface(tiny_tasks):
    from celebi.sim import Simulator, load_scene

    task = Task.load(tiny_tasks / "excavate-1.toml")
    scene = load_scene(tiny_tasks / "tiny.toml")
    x = particles_from_height_map(task.target, task.grid, dx=scene.grid.dx,
                                  particles_per_cell=scene.soil.particles_per_cell, seed=0)
    sim = Simulator(scene, particles=x, arch="cpu", deterministic=True)
    state = sim.run(np.zeros((5, 6)))          # the soil settles, the tool stays in the air
    heights = ParticleHeightMap(task.grid, footprint_m=0.0125, surface_offset_m=0.005).heights(state.x)
    assert excavation_features(heights, task.grid, task.spec.reference_m).found
    # a lattice of spacing s reproduces a surface to within about s/2 on average
    assert np.abs(heights - task.target).mean() < 0.5 * scene.lattice_spacing


def test_gradient_reaches_theta(tiny_tasks):
    task = Task.load(tiny_tasks / "excavate-1.toml")
    sim = make_simulator(task, arch="cpu", deterministic=True)
    res = rollout_with_grad(task, [0.5, -0.9, 0.5, 0.5, 0.5], sim=sim)
    assert res.grad_theta.shape == (5,)
    assert np.all(np.isfinite(res.grad_theta)) and np.abs(res.grad_theta).max() > 0
