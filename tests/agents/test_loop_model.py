"""The loop's model predicts over its K samplings of the measured soil in one batch of environments
(`SoilModel.batch_sim`), and that batch holds the soil the model's own simulator holds after a refit:
each prediction equals the same K draws rolled out one at a time on the model's simulator (float64,
one thread: to rounding), with the skill's ideal timing and with the robot's planned one; a refit over
K samplings runs on that batch and fits what the K reconstructions give one at a time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.loop_model import SoilModel
from celebi.config_io import read_toml
from celebi.identify import IdentifyConfig, identify
from celebi.identify.parameters import apply_values
from celebi.identify.synthetic import Push, simulate_execution
from celebi.sim import load_scene
from celebi.sim.config import with_overrides
from celebi.tasks import Task, expected_rollout
from hw.config import load_hardware_config

pytestmark = pytest.mark.slow  # the tiny scene's kernels at one and four environments, reverse ones too
TINY = Path(__file__).parents[1] / "experiments" / "tiny" / "tiny.toml"  # the tests' tiny scene
# a short push along the middle of the 24 × 12 cm box
PUSH = Push(x_start_m=0.08, y_m=0.06, depth_m=0.012, length_m=0.03, speed_m_s=0.2, clearance_m=0.004)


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

        def alone(k: int = 3, **kw):
            return expected_rollout(task, theta, sim=model.sim, starts=model.starts[:k], **kw)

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

        # a refit over the K samplings runs on the batch, and leaves both simulators holding its fit:
        # the fit the same K reconstructions give one at a time on the model's simulator, to rounding
        apply_values(model.sim, {"friction_angle_deg": 40.0})  # the "world": this soil, its own sampling
        execution = simulate_execution(model.sim, PUSH, task.grid, name="push")
        start = {"friction_angle_deg": 30.0}
        config = IdentifyConfig(parameters=("friction_angle_deg",), iterations=2, learning_rate=0.5,
                                samplings=3, profile_points=0)
        apply_values(model.sim, start)
        fit = model.refit([execution], config)
        assert fit.values["friction_angle_deg"] != 30.0
        for e in range(batch.n_envs):
            assert batch.env_scene(e).material.friction_angle_deg == fit.values["friction_angle_deg"]
        assert model.sim.scene.material.friction_angle_deg == fit.values["friction_angle_deg"]
        apply_values(model.sim, start)
        one_at_a_time = identify([execution], scene, config, sim=model.sim)
        assert fit.values["friction_angle_deg"] == pytest.approx(one_at_a_time.values["friction_angle_deg"],
                                                                  rel=1e-9)
        assert fit.loss_fit_m == pytest.approx(one_at_a_time.loss_fit_m, rel=1e-7)
        assert fit.floor_m == pytest.approx(one_at_a_time.floor_m, rel=1e-6)

        # read to a floor: while the mean map's floor is above the line, further reconstructions of the
        # same measurement, a batch (4) at a time, up to max_samplings — the prediction those start soils
        # give one at a time; a line the reading meets stops it there, and nothing more is rebuilt
        first = model.predict(task, theta)
        grown = model.predict(task, theta, max_floor_m=1e-9, max_samplings=7)
        assert grown.samplings == 7 and len(model.starts) == 7
        assert_same_prediction(grown, alone(7))
        assert grown.floor_m < first.floor_m  # the floor falls with K
        assert model.batch_sim() is batch  # still sized for the restart's 3 samplings
        planned_grown = model.predict(task, theta, planned=True, max_floor_m=1e-9, max_samplings=5)
        assert_same_prediction(planned_grown, alone(5, tool_poses=poses))
        assert model.predict(task, theta, max_floor_m=grown.floor_m, max_samplings=11).samplings == 7
        assert model.predict(task, theta, max_floor_m=first.floor_m, max_samplings=11).samplings == 3
        assert len(model.starts) == 7
    finally:
        if model._batch is not None:
            model._batch.close()
        model.sim.close()


def test_the_loops_causal_guide_comes_from_a_map_of_its_own_model_cached_across_loops(tmp_path, monkeypatch):
    """With ``method = "causal"`` (the packaged loop's and the demo's), a phase begins with a causal
    map estimated on the loop's model — its scene and resolution, in batches on the model's batch
    simulator — and the excavation's map is cached, so the next loop (the next demo) loads it instead of
    estimating it again; a levelling phase's guide compares with the features of its measured start."""
    from agents.loop import LoopConfig, ModelConfig, level_task_from
    from agents.loop_model import LoopModel
    from celebi.causal.ace import AceConfig
    from celebi.causal.maps import CausalMap

    monkeypatch.setenv("CELEBI_CACHE", str(tmp_path / "cache"))
    spec = Task.load("excavate-1")
    scene = with_overrides(load_scene(spec.scene_path()), **read_toml(TINY, "profile")["scene_overrides"])
    config = LoopConfig(method="causal", causal=AceConfig(betas=[-1.0, 0.0, 1.0], samples=2),
                        model=ModelConfig(arch="cpu", precision="f64", deterministic=True, samplings=3))
    loop_model = LoopModel(config, scene, load_hardware_config())
    try:
        task = spec.read_on(scene)
        measured = task.height_map.heights(loop_model.model.sim.particles())
        loop_model.restart_from(measured, task.grid, seed=0)
        loop_model.begin_phase(spec, measured)
        [path] = (tmp_path / "cache" / "causal").glob("*.json")
        cmap = CausalMap.load(path)
        assert cmap.rollouts == 5 * 3 * 2 and loop_model.guide.causal_map.key == cmap.key
        # the push distance lengthens the hole, on the model as in the simulator's own map
        assert cmap.polarity[cmap.params.index("push_dist"), cmap.feature_index("length_m")] == 1
        stamp = path.stat().st_mtime_ns
        loop_model.begin_phase(spec, measured)   # the next loop's excavation phase: loaded, not estimated
        assert path.stat().st_mtime_ns == stamp and loop_model.guide.causal_map.key == cmap.key

        theta, losses, _ = loop_model.optimise(np.zeros(5), 1, seed=1, desc="causal")
        assert len(losses) == 1 and np.abs(theta).max() > 0  # the guided step moved Θ

        dug = task.height_map.heights(loop_model.model.sim.particles())
        start = loop_model.restart_from(dug, task.grid, seed=1)
        level = level_task_from(dug, start, spec, tmp_path / "level-task")
        loop_model.begin_phase(level, dug)
        assert loop_model.guide.initial_features is not None
        assert len(list((tmp_path / "cache" / "causal").glob("*.json"))) == 2   # its own map
    finally:
        if loop_model.model._batch is not None:
            loop_model.model._batch.close()
        loop_model.model.sim.close()
