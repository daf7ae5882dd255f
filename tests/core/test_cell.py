"""celebi.cell: the packaged cell loads, user cells lie over it, the shovel solid is consistent."""

from __future__ import annotations

import numpy as np
import pytest

from celebi.cell import CELLS_DIR, cell_names, load_cell, shovel_boxes
from celebi.errors import ConfigError


def test_packaged_cells_load():
    assert {"default", "paper"} <= set(cell_names())
    cell = load_cell()
    assert cell.container.size[2] > 0 and cell.shovel.wall_height > 0
    paper = load_cell("paper")
    assert paper.container.size != cell.container.size
    assert paper.container.base_T_container == cell.container.base_T_container, "paper.toml lies over default"


def test_user_cell_lists_only_what_differs(tmp_path):
    p = tmp_path / "lab.toml"
    p.write_text("[container.base_T_container]\nposition = [0.4, 0.0, 0.02]\n")
    cell = load_cell(p)
    assert cell.container.base_T_container.position == (0.4, 0.0, 0.02)
    assert cell.shovel == load_cell().shovel
    assert load_cell("lab.toml", base_dir=tmp_path) == cell


def test_unknown_keys_name_the_allowed_ones(tmp_path):
    p = tmp_path / "typo.toml"
    p.write_text("[shovel]\nblade_widht = 0.05\n")
    allowed = r"shovel\.blade_widht: unknown key; allowed: blade_length, blade_width, flange_T_tool"
    with pytest.raises(ConfigError, match=allowed):
        load_cell(p)
    p.write_text("[container]\nsize = [0.2, -0.1, 0.1]\n")
    with pytest.raises(ConfigError, match=r"container\.size\.1"):
        load_cell(p)
    with pytest.raises(ConfigError, match="unknown cell 'nope'; packaged cells"):
        load_cell("nope")
    p.write_text("[shovel]\nthickness = 0.05\n")
    with pytest.raises(ConfigError, match="thickness .* below half the blade_width"):
        load_cell(p)


def test_shovel_boxes_touch_without_overlapping_and_fill_the_described_solid():
    s = load_cell().shovel
    boxes = {b.name: b for b in s.boxes()}
    assert set(boxes) == {"blade", "side_plate_neg_y", "side_plate_pos_y", "back_plate"}
    lo = np.min([b.corners().min(axis=0) for b in boxes.values()], axis=0)
    hi = np.max([b.corners().max(axis=0) for b in boxes.values()], axis=0)
    np.testing.assert_allclose(lo, [-s.thickness, -s.blade_width / 2, 0.0], atol=1e-15)
    np.testing.assert_allclose(hi, [s.wall_height, s.blade_width / 2, s.blade_length], atol=1e-15)
    volume = sum(np.prod(2 * np.asarray(b.half)) for b in boxes.values())
    W, L, t, h = s.blade_width, s.blade_length, s.thickness, s.wall_height
    assert volume == pytest.approx(W * L * t + 2 * h * t * L + h * (W - 2 * t) * t, rel=1e-12)
    assert [b.name for b in shovel_boxes(W, L, t, 0.0)] == ["blade"]


def test_landmarks_and_camera_pose_follow_the_cell():
    cell = load_cell()
    L, W, _ = cell.container.size
    np.testing.assert_allclose(cell.container.landmark("front_wall"), [L, W / 2, 0.0])
    # the nominal camera looks down onto the container centre
    c_T_cam = cell.container_T_camera()
    np.testing.assert_allclose(c_T_cam.position[:2], [L / 2, W / 2], atol=1e-12)
    np.testing.assert_allclose(c_T_cam.rotation[:, 2], [0, 0, -1], atol=1e-12)
    assert (CELLS_DIR / "default.toml").is_file()


def test_a_cells_identified_soil_overrides_its_scenes_soil_and_is_refused_out_of_range(tmp_path):
    """`[soil]` (written by `celebi-agent calibrate soil`) reaches a model scene through
    `IdentifiedSoil.scene_overrides`; unset values leave the scene's own; a bad value names the field."""
    from celebi.cell import load_cell
    from celebi.sim import load_scene, with_overrides
    from celebi.sim.config import with_cell_soil

    path = tmp_path / "cell.toml"
    path.write_text("[soil]\nfriction_angle_deg = 35.5\ntool_friction = 0.3\nfloor_friction = 0.7\n")
    soil = load_cell(path).soil
    scene = with_overrides(load_scene(), **soil.scene_overrides())
    plain = load_scene()
    assert with_cell_soil(plain, load_cell(path)) == scene  # the one way a model takes a cell's soil
    assert with_cell_soil(plain, load_cell(path), {"tool": {"friction": 0.4}}).tool.friction == 0.4
    assert scene.material.friction_angle_deg == 35.5 and scene.tool.friction == 0.3
    assert scene.container.floor_friction == 0.7 and scene.container.friction == plain.container.friction
    assert scene.material.density == plain.material.density  # not identified: the scene's own
    assert load_cell().soil.scene_overrides() == {}
    path.write_text("[soil]\nfriction_angle_deg = 95.0\n")
    with pytest.raises(ConfigError, match="soil.friction_angle_deg"):
        load_cell(path)
