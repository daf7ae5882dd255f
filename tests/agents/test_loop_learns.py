"""The loop learns the soil: its prediction error falls from the first round to the second.

A simulated cell (the agents as processes over Zenoh on loopback, see conftest.py) whose world is the
tests' tiny scene (tests/experiments/tiny/tiny.toml: 2 cm cells, 5 substeps) at 2 particles per cell
with a soil far from the model's — a friction angle of 42° against the model's 30° — and the loop's
model the same tiny scene at 1 particle per cell. Both run on one CPU thread (``deterministic``) and
the rounds' executions are the robot's planned paths (no bags: the recorded joint states' timing is
the publisher thread's), so the run is the same every time.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import tomli_w

from celebi.config_io import read_toml
from tests.agents.conftest import module_cell

TINY_PROFILE = Path(__file__).parents[1] / "experiments" / "tiny" / "tiny.toml"  # the tests' tiny scene
TINY = read_toml(TINY_PROFILE, "profile")["scene_overrides"]
WORLD_SOIL = {"friction_angle_deg": 42.0}
TINY_WORLD = "deterministic = true\n" + tomli_w.dumps({"world": {"scene_overrides": {
    **TINY, "soil": {**TINY["soil"], "particles_per_cell": 2},
    "material": {**TINY["material"], **WORLD_SOIL}}}})


@pytest.fixture(scope="module")
def tiny_cell(tmp_path_factory, request):
    with module_cell(tmp_path_factory, request, world=TINY_WORLD) as cell:
        yield cell


@pytest.mark.slow  # ~1 min: agents start, two rounds of 4 + 4 predictions and an execution, one refit
def test_the_loops_prediction_error_falls_once_it_has_refitted_the_soil(tiny_cell, tmp_path):
    """Round 1 predicts with the scene's soil (φ 30°), round 2 with the soil refitted to round 1's
    execution. Without the refit this set-up's error falls by 0.14 mm (7.68 → 7.54 mm: round 2 digs the
    same Θ again), with it by 0.89 mm (→ 6.79 mm, φ 36°); the model's 1 particle per 2 cm cell is the
    rest of the error. The refit is sized for the test: φ alone, one Adam step of half the range, one
    reconstruction of the start (the refit over K on the model's batch: tests/agents/test_loop_model.py)."""
    from agents.loop import ModelConfig, PhaseConfig, load_loop_config, run_loop

    model = ModelConfig(deterministic=True, samplings=4, max_samplings=4,
                        scene_overrides={**TINY, "soil": {**TINY["soil"], "particles_per_cell": 1}})
    config = load_loop_config().replace(method="rmsprop-0.1", excavate=PhaseConfig(iterations=0),
                                        level_rounds=0, record=False, model=model)
    config = config.replace(identify=config.identify.replace(parameters=["friction_angle_deg"], iterations=2,
                                                             learning_rate=0.5, samplings=1,
                                                             gradient_samplings=None))
    said: list[str] = []
    report = run_loop(tiny_cell.settings, tiny_cell.prefix, "excavate-1", 2, config, out=tmp_path / "loop",
                      echo=said.append)
    first, second = json.loads((report / "loop.json").read_text())["rounds"]
    log = "\n".join(said)
    assert first["model_soil"] == pytest.approx({"friction_angle_deg": 30.0}), log  # the scene's soil
    assert first["identification"]["loss_fit_m"] < first["identification"]["loss_start_m"], log
    assert second["model_soil"] == pytest.approx(first["identified"]), log  # toward the world's 42°:
    assert second["model_soil"]["friction_angle_deg"] > 33.0, log
    assert second["identified"] is None and "is skipped" in log  # the last round's refit: nothing uses it
    assert second["prediction_error_planned_m"] < first["prediction_error_planned_m"] - 5e-4, log
    assert second["prediction_error_ideal_m"] < first["prediction_error_ideal_m"], log
    assert "model soil predicted with" in log
