"""The loop's model predicts over its K samplings of the measured soil in one batch of environments
(`SoilModel.batch_sim`), and that batch holds the soil the model's own simulator holds after a refit:
each prediction equals the same K draws rolled out one at a time on the model's simulator (float64,
one thread: to rounding), with the skill's ideal timing and with the robot's planned one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.loop_model import SoilModel
from celebi.config_io import read_toml
from celebi.identify.parameters import apply_values
from celebi.sim import load_scene
from celebi.sim.config import with_overrides
from celebi.tasks import Task, expected_rollout
from hw.config import load_hardware_config

pytestmark = pytest.mark.slow  # the tiny scene's forward kernels, at one and at four environments
TINY = Path(__file__).parents[1] / "experiments" / "tiny" / "tiny.toml"  # the tests' tiny scene


def assert_same_prediction(got, want) -> None:
    np.testing.assert_allclose(got.heights, want.heights, rtol=0, atol=1e-9)
    assert got.loss == pytest.approx(want.loss, rel=1e-7, abs=1e-12)
    np.testing.assert_allclose(got.sample_losses, want.sample_losses, rtol=1e-7, atol=1e-12)
    assert got.samplings == want.samplings and got.timing == want.timing
    assert got.floor_m == pytest.approx(want.floor_m, rel=1e-6)


def test_the_models_predictions_over_its_samplings_run_in_one_batch_on_the_fitted_soil():
    spec = Task.load("excavate-1")  # the packaged task (its skill in the robot's limits) on the tiny scene
    scene = with_overrides(load_scene(spec.scene_path()), **read_toml(TINY, "profile")["scene_overrides"])
    model = SoilModel(scene, load_hardware_config(), arch="cpu", precision="f64", deterministic=True)
    try:
        task = spec.read_on(scene)
        measured = task.height_map.heights(model.sim.particles())  # the scene's own flat soil
        model.restart_from(measured, task.grid, seed=0, samplings=1)
        assert model.batch_sim() is model.sim  # one sampling: no batch
        model.restart_from(measured, task.grid, seed=0, samplings=3)
        batch = model.batch_sim()
        assert batch is not model.sim and batch.n_envs == 4 and batch.n_particles == model.n
        theta = np.array([0.3, -0.2, 0.1, 0.0, 0.2])
        poses = model.planned_poses(task, theta)

        def alone(**kw):
            return expected_rollout(task, theta, sim=model.sim, starts=model.starts, **kw)

        ideal, planned = model.predict(task, theta), model.predict(task, theta, planned=True)
        assert_same_prediction(ideal, alone())
        assert_same_prediction(planned, alone(tool_poses=poses))
        assert ideal.samplings == 3 and np.abs(ideal.heights - planned.heights).mean() > 0.0

        # a refit sets the model's simulator; the next prediction is made on that soil, in every environment
        fitted = {"friction_angle_deg": 42.0, "tool_friction": 0.6}
        apply_values(model.sim, fitted)
        refitted = model.predict(task, theta)
        assert model.batch_sim() is batch  # the same batch, set to the fitted soil (nothing compiled again)
        for e in range(batch.n_envs):
            assert batch.env_scene(e).material.friction_angle_deg == 42.0
            assert batch.friction_of(e)["tool"] == 0.6
        assert_same_prediction(refitted, alone())
        assert np.abs(refitted.heights - ideal.heights).max() > 1e-4  # a different soil digs differently
    finally:
        if model._batch is not None:
            model._batch.close()
        model.sim.close()
