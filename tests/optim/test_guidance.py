"""Causal guidance rules on constructed causal maps, features and synthetic height maps."""

import math

import numpy as np
import pytest

from celebi.causal.ace import AceConfig, AceEstimate
from celebi.causal.maps import CausalMap
from celebi.features import levelling_features
from celebi.optim.guidance import (
    ExcavationGuidanceConfig,
    LevellingGuidanceConfig,
    Phase,
    excavation_guidance,
    levelling_guidance,
    levelling_phase,
)
from celebi.perception import HeightMapGrid

EX_FEATURES = ["depth_m", "start_m", "length_m"]
LV_FEATURES = ["hole_area_m2", "hole_start_m", "peak_start_m", "peak_end_m"]


def make_map(params, features, strength, polarity) -> CausalMap:
    """A causal map whose strong effects are the non-zero strengths."""
    strength = np.asarray(strength, float)
    P, M = strength.shape
    z = np.zeros((P, M))
    est = AceEstimate(betas=np.array([-1.0, 0.0, 1.0]), mean=np.zeros((P, 3, M)), std=np.zeros((P, 3, M)),
                      defined=np.ones((P, 3, M)), ace=np.zeros((P, 3, M)), guarded=z.astype(bool),
                      reference_defined=np.ones((P, M), bool), undefined=z.astype(int), strength=strength,
                      slope=np.asarray(polarity, float), polarity=np.asarray(polarity, int), noise=z,
                      strong=strength > 0)
    return CausalMap(task="synthetic", skill="excavate", params=params, features=features,
                     config=AceConfig(), estimate=est)


# move → start (+, strong), ins → depth (+, strong), push_dist → length (+, strong) and depth (weaker)
EX_MAP = make_map(["move", "rot", "ins", "push_dist"], EX_FEATURES,
                  [[0, 0.8, 0], [0, 0, 0], [0.6, 0, 0], [0.3, 0, 0.9]],
                  [[0, 1, 0], [0, 0, 0], [1, 0, 0], [1, 0, 1]])
TARGET = {"depth_m": 0.02, "start_m": 0.07, "length_m": 0.05}


def test_excavation_steps_grow_with_distance_and_shrink_at_the_target():
    cfg = ExcavationGuidanceConfig()
    far = excavation_guidance(EX_MAP, {"depth_m": 0.005, "start_m": 0.12, "length_m": 0.01}, TARGET, cfg)
    near = excavation_guidance(EX_MAP, {"depth_m": 0.0195, "start_m": 0.071, "length_m": 0.049}, TARGET, cfg)
    assert far.lr[0] > 0.8 * cfg.alpha_max and far.lr[2] > 0.8 * cfg.alpha_max
    assert np.all(near.lr[[0, 2, 3]] < 0.2 * cfg.alpha_max)
    assert far.lr[1] == near.lr[1] == cfg.alpha_min                 # rot: no strong effect → suppressed
    # ins is depth's strongest cause; push_dist's depth step is scaled by its relative strength 0.3/0.6
    only_depth = excavation_guidance(EX_MAP, {"depth_m": 0.0, "start_m": 0.07, "length_m": 0.05}, TARGET, cfg)
    assert only_depth.lr[3] == pytest.approx(0.5 * only_depth.lr[2])


def test_excavation_direction_follows_the_ace_toward_the_target():
    g = excavation_guidance(EX_MAP, {"depth_m": 0.03, "start_m": 0.05, "length_m": 0.08}, TARGET)
    # hole too deep → ins down (polarity +); starts too early → move up; too long → push_dist down
    assert g.signs.tolist() == [1, 0, -1, -1]
    at_target = excavation_guidance(EX_MAP, dict(TARGET), TARGET)
    assert at_target.signs.tolist() == [0, 0, 0, 0]                  # at target: the gradient decides


def test_undefined_feature_gives_no_direction():
    # no hole: depth and length 0, start NaN
    g = excavation_guidance(EX_MAP, {"depth_m": 0.0, "start_m": math.nan, "length_m": 0.0}, TARGET)
    assert g.lr[0] == ExcavationGuidanceConfig().alpha_min and g.signs[0] == 0   # move: only start → none
    assert g.signs[2] == 1 and g.signs[3] == 1                                   # dig deeper, longer
    assert "no strong effect with a defined feature" in g.reasons[0]


GRID = HeightMapGrid((0.0, 0.0), 0.005, (48, 24))
LEVEL = 0.05


def surface(hole=None, peak=None) -> np.ndarray:
    """A flat surface with a 1 cm deep hole over x ∈ hole and a 1 cm high peak over x ∈ peak (m)."""
    h = np.full(GRID.shape, LEVEL)
    x = (np.arange(GRID.shape[0]) + 0.5) * GRID.cell_size
    if hole:
        h[(x > hole[0]) & (x < hole[1]), 4:20] -= 0.01
    if peak:
        h[(x > peak[0]) & (x < peak[1]), 4:20] += 0.01
    return h


def feats(h):
    return levelling_features(h, GRID, LEVEL)


INITIAL = feats(surface(hole=(0.06, 0.11), peak=(0.12, 0.17)))


@pytest.mark.parametrize("now, phase", [
    (surface(peak=(0.12, 0.17)), Phase.NO_HOLES),
    (surface(hole=(0.06, 0.09), peak=(0.09, 0.14)), Phase.PEAK_PUSHED_BACK),       # carried along −x
    (surface(hole=(0.06, 0.11), peak=(0.12, 0.17)), Phase.NO_CHANGE),               # missed
    (surface(hole=(0.06, 0.11), peak=(0.12, 0.155)), Phase.PEAK_PARTIALLY_MOVED),   # far edge moved along −x
    (surface(hole=(0.06, 0.11), peak=(0.12, 0.185)), Phase.HOLE_NOT_FILLED),        # far edge pushed away
    (surface(hole=(0.06, 0.11), peak=(0.135, 0.17)), Phase.HOLE_NOT_FILLED),        # moved the wrong way
    (surface(hole=(0.06, 0.11)), Phase.HOLE_NOT_FILLED),                            # peak gone, hole left
])
def test_levelling_phases_on_synthetic_height_maps(now, phase):
    assert INITIAL.hole_found and INITIAL.peak_found
    assert levelling_phase(feats(now), INITIAL) == phase


def test_partial_move_follows_the_travel_direction():
    # with a stroke along +x, a far edge moved to larger x is the partial move; along −x it is not
    now = feats(surface(hole=(0.06, 0.11), peak=(0.12, 0.185)))
    forward = LevellingGuidanceConfig(travel_sign=1)
    assert levelling_phase(now, INITIAL, forward) == Phase.PEAK_PARTIALLY_MOVED
    smeared_back = feats(surface(hole=(0.06, 0.11), peak=(0.12, 0.155)))
    assert levelling_phase(smeared_back, INITIAL) == Phase.PEAK_PARTIALLY_MOVED


# level map: descend → hole area (−), peak end (−); level → peak start (+: a shorter stroke ends further);
# move → peak end (+); rot: nothing
LV_MAP = make_map(["rot", "move", "descend", "level"], LV_FEATURES,
                  [[0, 0, 0, 0], [0, 0, 0, 0.5], [0.7, 0, 0, 0.4], [0, 0, 0.6, 0]],
                  [[0, 0, 0, 0], [0, 0, 0, 1], [-1, 0, 0, -1], [0, 0, 1, 0]])


def test_each_phase_moves_its_causal_parameters_in_the_corrected_direction():
    cfg = LevellingGuidanceConfig()
    hole_left = levelling_guidance(LV_MAP, feats(surface(hole=(0.06, 0.11))), INITIAL, cfg)
    assert hole_left.phase == Phase.HOLE_NOT_FILLED.value
    assert hole_left.lr.tolist() == [0, 0, cfg.alpha_phase, 0] and hole_left.signs[2] == 1  # area↓: descend↑
    missed = levelling_guidance(LV_MAP, INITIAL, INITIAL, cfg)
    assert missed.phase == Phase.NO_CHANGE.value
    # pe must move along −x: move (+ polarity) ↓, descend (− polarity) ↑; ps along −x: level ↓
    assert missed.signs.tolist() == [0, -1, 1, -1] and missed.lr[0] == 0
    partial = levelling_guidance(LV_MAP, feats(surface(hole=(0.06, 0.11), peak=(0.12, 0.155))), INITIAL, cfg)
    assert partial.phase == Phase.PEAK_PARTIALLY_MOVED.value and partial.lr.tolist() == [0, 0, 0, 0.1]
    done = levelling_guidance(LV_MAP, feats(surface()), INITIAL, cfg)
    assert done.phase == Phase.NO_HOLES.value and np.all(done.lr == cfg.alpha_fine) and not done.signs.any()


def test_a_phase_without_known_causes_falls_back_to_the_gradient():
    empty = make_map(["rot", "move", "descend", "level"], LV_FEATURES, np.zeros((4, 4)), np.zeros((4, 4)))
    g = levelling_guidance(empty, INITIAL, INITIAL)
    assert np.all(g.lr == LevellingGuidanceConfig().alpha_phase) and not g.signs.any()


def test_a_phase_whose_causes_are_at_their_bounds_falls_back_to_the_gradient():
    """Seen on level-3: the one cause of the phase's feature pinned at +1 froze a run for 16 epochs."""
    hole_left = feats(surface(hole=(0.06, 0.11)))
    free = levelling_guidance(LV_MAP, hole_left, INITIAL, theta=np.array([0.0, 0.0, 0.5, 0.0]))
    assert free.lr.tolist() == [0, 0, 0.1, 0] and free.signs[2] == 1
    pinned = levelling_guidance(LV_MAP, hole_left, INITIAL, theta=np.array([0.0, 0.0, 1.0, 0.0]))
    assert np.all(pinned.lr == LevellingGuidanceConfig().alpha_phase) and not pinned.signs.any()
    assert "bounds" in pinned.reasons[-1]


def test_direction_follows_the_local_slope_of_a_non_monotone_response():
    # hole area against descend: smallest at β = 0 (U-shaped), as measured on level-1
    cmap = make_map(["rot", "move", "descend", "level"], LV_FEATURES,
                    [[0, 0, 0, 0], [0, 0, 0, 0], [5.0, 0, 0, 0], [0, 0, 0, 0]],
                    [[0, 0, 0, 0], [0, 0, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 0]])
    cmap.estimate.mean[2, :, 0] = [24e-4, 1.6e-4, 19e-4]          # β = −1, 0, 1
    cmap.estimate.std[2, :, 0] = 1e-4
    assert cmap.local_polarity(2, 0, -0.5) == -1 and cmap.local_polarity(2, 0, 0.5) == 1
    hole_left = feats(surface(hole=(0.06, 0.11)))
    shallow = levelling_guidance(cmap, hole_left, INITIAL, theta=np.array([0, 0, -0.5, 0]))
    deep = levelling_guidance(cmap, hole_left, INITIAL, theta=np.array([0, 0, 0.5, 0]))
    assert shallow.signs[2] == 1 and deep.signs[2] == -1               # toward the minimum from both sides
    assert levelling_guidance(cmap, hole_left, INITIAL).signs[2] == 1  # without Θ: the global sign
    # a segment whose change is within the noise falls back to the global polarity
    cmap.estimate.std[2, :, 0] = 4e-3
    assert cmap.local_polarity(2, 0, 0.5) == -1


def test_the_gradient_direction_ablation_keeps_who_moves_and_alpha_but_not_the_polarity_signs():
    pushed = feats(surface(hole=(0.06, 0.09), peak=(0.09, 0.14)))
    rule = levelling_guidance(LV_MAP, pushed, INITIAL)
    ablated = levelling_guidance(LV_MAP, pushed, INITIAL, LevellingGuidanceConfig(direction="gradient"))
    assert rule.phase == ablated.phase == Phase.PEAK_PUSHED_BACK.value
    assert ablated.lr.tolist() == rule.lr.tolist() and rule.signs.any()
    assert not ablated.signs.any() and "gradient's direction" in ablated.reasons[2]


def test_every_ablation_is_a_valid_rule_that_changes_what_its_name_says():
    from celebi.optim.methods import ABLATIONS

    base = LevellingGuidanceConfig()
    made = {name: m.levelling_config(base) for name, m in ABLATIONS.items()}
    assert made["causal@gradient-direction"] == base.model_copy(update={"direction": "gradient"})
    assert made["causal@alpha-phase-0.03"] == base.model_copy(update={"alpha_phase": 0.03})
    assert made["causal@no-hole-goal"] == base.model_copy(update={"pushed_back_goals": ["peak_start_m"]})
    assert made["causal@ace-samples-9"] == base and ABLATIONS["causal@ace-samples-9"].ace_samples == 9


def test_peak_pushed_back_without_its_hole_goal_only_carries_the_peak():
    pushed = feats(surface(hole=(0.06, 0.09), peak=(0.09, 0.14)))
    both = levelling_guidance(LV_MAP, pushed, INITIAL)
    # descend is the hole area's cause, level the peak start's: without the hole goal descend stays still
    assert both.lr.tolist() == [0, 0, 0.1, 0.1]
    carry_only = LevellingGuidanceConfig(pushed_back_goals=["peak_start_m"])
    carry = levelling_guidance(LV_MAP, pushed, INITIAL, carry_only)
    assert carry.lr.tolist() == [0, 0, 0, 0.1] and carry.signs[3] == both.signs[3] == -1
    with pytest.raises(ValueError, match="pushed_back_goals"):
        LevellingGuidanceConfig(pushed_back_goals=[])
