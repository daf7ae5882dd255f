"""Causal guidance of Eq. 2: the step sizes α (the paper's C) and the direction correction G.

Both rules read a `celebi.causal.maps.CausalMap` (which θn strongly cause which λm, and with
which polarity) and the features of the last rollout; they return per-parameter step sizes and
signs that `celebi.optim.RMSprop.step(theta, grad, lr=..., signs=...)` applies. Every rule and
its reason is in docs/optimisation.md.

Excavation (`excavation_guidance`):
- θn with no strong effect: α_n = α_min (suppressed, not frozen: the gradient still steers it).
- θn with strong effects: α_n = α_max · max over its strong features m of
  w_nm · σ(k · |λm − λm*| / s_m − c), where w_nm = strength_nm / max_n' strength_n'm is θn's
  strength relative to the strongest cause of λm, and s_m the feature's scale. Far from the
  target the step is α_max · w, at the target σ(−c) of it: the steps shrink as the hole takes
  shape, which is where the stability comes from.
- Direction: for a strongly causal θn the sign of its change is sign(λm* − λm) · polarity_nm
  for the feature m that set its step, the polarity taken locally at the current θn where the
  response curve's slope there stands out of the noise (`CausalMap.local_polarity`); a feature
  that is undefined now (no hole: its start is NaN) or at its target (|λm − λm*| ≤ tolerance)
  gives no direction, and the gradient's is kept.

Levelling (`levelling_phase`, `levelling_guidance`): the surface phase of Table I (our reading,
see the module docs of `levelling_phase`) picks the features to move and which way; the
parameters strongly causal for those features move with a fixed step α_phase in the direction
the ACE polarity says moves each feature the wanted way; the others keep still. "No Holes"
fine-tunes every parameter at α_fine along the gradient.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Literal

import numpy as np
from pydantic import Field

from celebi.config_io import ConfigModel


class ExcavationGuidanceConfig(ConfigModel):
    """Step-size and direction rule of the excavation guidance (defaults: docs/optimisation.md)."""

    alpha_max: float = Field(0.1, gt=0.0, le=1.0)
    alpha_min: float = Field(0.01, ge=0.0, le=1.0)
    sigmoid_k: float = Field(4.0, gt=0.0)
    sigmoid_c: float = Field(2.0)
    scales: dict[str, float] = Field(default_factory=lambda: {"depth_m": 0.005, "start_m": 0.01,
                                                              "length_m": 0.01})
    tolerance: dict[str, float] = Field(default_factory=lambda: {"depth_m": 0.001, "start_m": 0.0025,
                                                                 "length_m": 0.0025})


class LevellingGuidanceConfig(ConfigModel):
    """Phase thresholds and fixed step sizes of the levelling guidance."""

    hole_area_threshold_m2: float = Field(1e-4, gt=0.0, description="τa: 4 cells of 5 mm")
    same_position_m: float = Field(0.005, gt=0.0, description="≈ in Table I: within one cell")
    alpha_phase: float = Field(0.1, gt=0.0, le=1.0)
    alpha_fine: float = Field(0.1, ge=0.0, le=1.0, description=(
        "No Holes: every parameter along the gradient. Not the paper's small 'fine-tune' step: at "
        "0.01 a run that fills the hole early stalls with the bumps left (docs/optimisation.md §7)"))
    travel_sign: int = Field(-1, description="+1 / −1: the levelling stroke travels along ±x")
    direction: Literal["polarity", "gradient"] = Field("polarity", description=(
        "which way a phase's parameters step: the ACE polarity that moves each feature the wanted way "
        "(Table I's rule), or the loss gradient's (an ablation: the phase still picks who moves, and α)"))
    pushed_back_goals: list[Literal["hole_area_m2", "peak_start_m"]] = Field(
        default_factory=lambda: ["hole_area_m2", "peak_start_m"], min_length=1, description=(
            "what Peak Pushed Back drives: fill the hole (area down) and carry the peak (start along the "
            "travel); one of them alone is an ablation"))


EXCAVATION_DEFAULTS = ExcavationGuidanceConfig()
LEVELLING_DEFAULTS = LevellingGuidanceConfig()


def _value(v) -> float:
    """A feature value; None (JSON's NaN) and a missing feature are undefined (NaN)."""
    return math.nan if v is None else float(v)


def _sigmoid(z: float) -> float:
    return 1.0 / (1.0 + math.exp(-z))


@dataclass(frozen=True)
class Guidance:
    """What a rule decided for one step: α and G per parameter, and why (for the epoch log)."""

    lr: np.ndarray
    signs: np.ndarray
    reasons: list[str]
    phase: str | None = None


def _polarity(causal_map, n: int, m: int, theta) -> int:
    if theta is None:
        return int(causal_map.polarity[n, m])
    return causal_map.local_polarity(n, m, float(theta[n]))


def excavation_guidance(causal_map, features: dict[str, float], target: dict[str, float],
                        config: ExcavationGuidanceConfig = EXCAVATION_DEFAULTS, theta=None) -> Guidance:
    """α and G for the next excavation step from the current and target features (NaN = undefined);
    with the current ``theta`` the direction uses the map's local polarity at θn."""
    P = len(causal_map.params)
    strength, strong = causal_map.strength, causal_map.strong
    best_cause = np.max(np.where(strong, strength, 0.0), axis=0)         # (M,)
    lr, signs, reasons = np.full(P, config.alpha_min), np.zeros(P, dtype=int), []
    for n, name in enumerate(causal_map.params):
        choice = None  # (α, feature, sign)
        for m, feat in enumerate(causal_map.features):
            if not strong[n, m]:
                continue
            current, wanted = _value(features.get(feat)), _value(target.get(feat))
            weight = strength[n, m] / best_cause[m]
            if not (math.isfinite(current) and math.isfinite(wanted)):
                continue                                                   # undefined now: no distance
            gap = wanted - current
            alpha = config.alpha_max * weight * _sigmoid(
                config.sigmoid_k * abs(gap) / config.scales.get(feat, 0.01) - config.sigmoid_c)
            at_target = abs(gap) <= config.tolerance.get(feat, 0.0)
            sign = 0 if at_target else int(np.sign(gap) * _polarity(causal_map, n, m, theta))
            if choice is None or alpha > choice[0]:
                choice = (alpha, feat, sign)
        if choice is None:
            reasons.append(f"{name}: no strong effect with a defined feature → α_min, gradient's direction")
            continue
        lr[n], signs[n] = choice[0], choice[2]
        way = {1: "increase", -1: "decrease", 0: "gradient's direction"}[choice[2]]
        reasons.append(f"{name}: {choice[1]} → α {choice[0]:.3f}, {way}")
    return Guidance(lr=lr, signs=signs, reasons=reasons)


class Phase(str, Enum):
    """The surface phases of the paper's Table I."""

    NO_HOLES = "No Holes"
    PEAK_PUSHED_BACK = "Peak Pushed Back"
    NO_CHANGE = "No Change"
    PEAK_PARTIALLY_MOVED = "Peak Partially Moved"
    HOLE_NOT_FILLED = "Hole Not Filled"


def levelling_phase(current, initial, config: LevellingGuidanceConfig = LEVELLING_DEFAULTS) -> Phase:
    """The phase of Table I, from the current and the initial `LevellingFeatures`, checked in order.

    Our reading of the garbled table (i = initial state of this levelling attempt; t = the travel
    sign, −1 here because the stroke travels along −x, pushing the peak ahead of the hole back):

    1. No Holes: λha < τa.
    2. Peak Pushed Back: t·(λps − λpsi) > δ — the peak's near edge moved along the travel, into
       the hole: the peak is carried as a whole (the paper's λpsi > λps for t = −1).
    3. No Change: |λps − λpsi| ≤ δ and |λpe − λpei| ≤ δ — the tool missed the peak.
    4. Peak Partially Moved: |λps − λpsi| ≤ δ and t·(λpe − λpei) > δ — the far edge moved along the
       travel but the near edge stayed: the peak was smeared, not carried.
    5. Hole Not Filled: every other case with a hole left — including a peak that vanished or
       moved against the travel, and no peak at all (peak features undefined).
    """
    if current.hole_area_m2 < config.hole_area_threshold_m2:
        return Phase.NO_HOLES
    if current.peak_found and initial.peak_found:
        t, d = config.travel_sign, config.same_position_m
        moved_start = t * (current.peak_start_m - initial.peak_start_m)
        moved_end = t * (current.peak_end_m - initial.peak_end_m)
        if moved_start > d:
            return Phase.PEAK_PUSHED_BACK
        if abs(moved_start) <= d and abs(moved_end) <= d:
            return Phase.NO_CHANGE
        if abs(moved_start) <= d and moved_end > d:
            return Phase.PEAK_PARTIALLY_MOVED
    return Phase.HOLE_NOT_FILLED


def phase_goals(phase: Phase, travel_sign: int,
                pushed_back: tuple[str, ...] = ("hole_area_m2", "peak_start_m")) -> list[tuple[str, int]]:
    """The features a phase must move and the sign of the wanted change of each.

    Peak Pushed Back: keep filling the hole (area ↓) and carrying the peak (start along t); with
    ``pushed_back``, only the goals named there.
    No Change: reach the peak (its far edge, then its near edge, along t). Peak Partially Moved:
    carry the near edge too (start along t). Hole Not Filled: fill the hole (area ↓).
    """
    t = travel_sign
    return {
        Phase.NO_HOLES: [],
        Phase.PEAK_PUSHED_BACK: [g for g in (("hole_area_m2", -1), ("peak_start_m", t))
                                 if g[0] in pushed_back],
        Phase.NO_CHANGE: [("peak_end_m", t), ("peak_start_m", t)],
        Phase.PEAK_PARTIALLY_MOVED: [("peak_start_m", t)],
        Phase.HOLE_NOT_FILLED: [("hole_area_m2", -1)],
    }[phase]


def levelling_guidance(causal_map, current, initial,
                       config: LevellingGuidanceConfig = LEVELLING_DEFAULTS, theta=None) -> Guidance:
    """α and G for the next levelling step: the phase's causally relevant parameters move (with
    ``theta``, in the direction of the map's local polarity at θn; with ``config.direction`` "gradient",
    along the gradient)."""
    phase = levelling_phase(current, initial, config)
    P = len(causal_map.params)
    goals = phase_goals(phase, config.travel_sign, tuple(config.pushed_back_goals))
    if not goals:
        return Guidance(lr=np.full(P, config.alpha_fine), signs=np.zeros(P, dtype=int), phase=phase.value,
                        reasons=["hole filled: every parameter fine-tunes along the gradient"])
    lr, signs, reasons = np.zeros(P), np.zeros(P, dtype=int), []
    for n, name in enumerate(causal_map.params):
        relevant = [(causal_map.strength[n, causal_map.feature_index(f)], f, want) for f, want in goals
                    if causal_map.strong[n, causal_map.feature_index(f)]]
        if not relevant:
            reasons.append(f"{name}: not causal for {phase.value} → still")
            continue
        _, feat, want = max(relevant)
        lr[n] = config.alpha_phase
        way = "up" if want > 0 else "down"
        if config.direction == "gradient":
            reasons.append(f"{name}: moves {feat} {way} → the gradient's direction")
            continue
        signs[n] = int(want * _polarity(causal_map, n, causal_map.feature_index(feat), theta))
        reasons.append(f"{name}: moves {feat} {way} → {'+' if signs[n] > 0 else '−'}")
    if not lr.any():  # no parameter is known to cause what the phase needs: let the gradient decide
        lr[:] = config.alpha_phase
        reasons.append(f"no strong cause of {[g[0] for g in goals]}: all parameters along the gradient")
    elif theta is not None and all(_at_bound(theta[n], signs[n]) for n in np.flatnonzero(lr)):
        # the phase's causes are at the end of their range: a step would change nothing, ever
        lr[:], signs[:] = config.alpha_phase, 0
        reasons.append(f"the causes of {[g[0] for g in goals]} are at their bounds: all parameters along "
                       "the gradient")
    return Guidance(lr=lr, signs=signs, reasons=reasons, phase=phase.value)


def _at_bound(theta_n: float, sign: int) -> bool:
    """Whether a step of θn (kept in [−1, 1]) in direction ``sign`` cannot move it."""
    return (sign > 0 and theta_n >= 1.0) or (sign < 0 and theta_n <= -1.0)
