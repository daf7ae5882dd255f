"""Noise floors of height maps: how far apart two readings of the same soil are.

A simulated height map depends on how the soil's continuum was sampled into particles (and, for
an environment draw, on a slightly different surface and tool start): two samplings of the same
soil, put through the same skill, read two different maps. The **floor** of a reading is the
mean |Δh| over the cells expected between two independent readings of it; no difference smaller
than the floor means anything, and no loss against a target can go below it.

- `pairwise_distance`: the largest mean |Δh| between any two of a set of maps (what the
  yardstick benchmark reports for single samplings);
- `mean_floor`: the floor of the *mean* of K maps, from the spread of the K maps themselves;
- `floors_table`: the floors measured by `celebi perception bench` (``floors.json`` beside this
  module), for the resolution a single reading was made at.
"""

from __future__ import annotations

import itertools
import json
import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from celebi.errors import ConfigError

FLOORS_FILE = Path(__file__).with_name("floors.json")
#: the largest floor at which a number may decide something (issue 24)
DECISION_FLOOR_M = 0.35e-3


def _stack(maps) -> np.ndarray:
    maps = np.asarray(maps, dtype=float)
    if maps.ndim != 3 or len(maps) < 2:
        raise ConfigError(f"need at least two height maps of one shape, (K, nx, ny); got shape {maps.shape}")
    return maps


def pairwise_distance(maps) -> float:
    """The largest mean |Δh| (m) between any two of ``maps`` (K, nx, ny)."""
    maps = _stack(maps)
    return max(float(np.abs(a - b).mean()) for a, b in itertools.combinations(maps, 2))


def mean_floor(maps) -> float:
    """The floor (m) of the mean of ``maps`` (K ≥ 2 readings of one soil, (K, nx, ny)).

    Two independent means of K readings differ in cell c by a variable of standard deviation
    σ_c √(2/K) (σ_c: the cell's spread over readings, estimated from these K); taken as normal,
    its expected magnitude is 2σ_c / √(πK), and the floor is that averaged over the cells.
    """
    maps = _stack(maps)
    k = len(maps)
    sigma = maps.std(axis=0, ddof=1)
    return float((2.0 * sigma / math.sqrt(math.pi * k)).mean())


@lru_cache(maxsize=1)
def floors_table() -> dict:
    """The committed floors of `celebi perception bench` (empty when not measured yet)."""
    if not FLOORS_FILE.is_file():
        return {}
    return json.loads(FLOORS_FILE.read_text())


def single_reading_floor(particles_per_cell: int, dx_m: float, state: str = "dug") -> float | None:
    """The measured floor (m) of one reading at a resolution (``state``: ``flat`` — settled soil
    before anything moves — or ``dug`` — after the benchmark's skill), or None if not measured."""
    if state not in ("flat", "dug"):
        raise ConfigError(f"state must be 'flat' or 'dug', got {state!r}")
    for row in floors_table().get("resolutions", []):
        if row["particles_per_cell"] == int(particles_per_cell) and math.isclose(row["dx_m"], dx_m):
            return float(row["surface"][state]["distance_m"])
    return None


def reading_floor(maps, scene) -> float | None:
    """The floor of the mean of ``maps`` (K, nx, ny) read from ``scene``'s soil: from their own spread
    when K ≥ 2, else the measured single-reading floor of the scene's resolution (None: not measured,
    or no scene)."""
    maps = np.asarray(maps, dtype=float)
    if len(maps) >= 2:
        return mean_floor(maps)
    if scene is None:
        return None
    return single_reading_floor(scene.soil.particles_per_cell, scene.grid.dx)


def format_floor(floor_m: float | None) -> str:
    """``floor 0.31 mm`` (with a warning mark above the decision floor), or ``floor not measured``."""
    if floor_m is None or not math.isfinite(floor_m):
        return "floor not measured"
    limit = DECISION_FLOOR_M * 1e3
    mark = "" if floor_m <= DECISION_FLOOR_M else f" (above the {limit:.2f} mm decision floor)"
    return f"floor {floor_m * 1e3:.2f} mm{mark}"
