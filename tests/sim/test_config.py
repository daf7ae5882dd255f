"""Scene configuration: defaults load, bad values fail with the field's name and the rule."""

from __future__ import annotations

import pytest

from celebi.errors import ConfigError
from celebi.sim import load_scene, scene_from_dict, with_overrides
from celebi.sim.config import SCENES_DIR


@pytest.mark.parametrize("name", ["default.toml", "paper.toml"])
def test_packaged_scenes_load(name):
    scene = load_scene(SCENES_DIR / name)
    assert scene.time.substeps == 20 and scene.time.dt == 0.01


def test_paper_scene_has_about_27k_particles():
    scene = load_scene(SCENES_DIR / "paper.toml")
    lo, hi = scene.soil.box_min, scene.soil.box_max
    volume = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2])
    assert 25_000 < volume / scene.particle_volume < 30_000


def test_unknown_field_is_rejected_by_name():
    with pytest.raises(ConfigError, match="material.friction_angle"):
        scene_from_dict({"material": {"friction_angle": 30}})


def test_poisson_ratio_out_of_range_names_field():
    with pytest.raises(ConfigError, match=r"material\.poisson_ratio.*0\.49"):
        scene_from_dict({"material": {"poisson_ratio": 0.5}})


def test_soil_outside_container_is_rejected():
    with pytest.raises(ConfigError, match="soil box along z"):
        scene_from_dict({"soil": {"box_max": [0.24, 0.12, 0.5]}})


def test_unstable_time_step_is_rejected_with_the_fields_to_change():
    with pytest.raises(ConfigError, match=r"time\.substeps.*youngs_modulus"):
        with_overrides(load_scene(), material={"youngs_modulus": 1e7})


def test_missing_scene_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_scene(tmp_path / "nope.toml")


def test_invalid_toml(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid\ndx = 0.01")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scene(bad)
