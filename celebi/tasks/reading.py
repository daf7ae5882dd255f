"""An expected rollout read until its floor is met: K chosen by measurement, not fixed in advance.

The floor of a mean of K readings falls as 1/√K from a spread that depends on the skill and the soil
(`celebi.perception.floor.mean_floor`): a levelling skill that moves a lot of soil spreads its
samplings' maps wider than a shallow dig, and the K that reads one at 0.25 mm leaves the other just
above the decision floor (the loop's demo: 0.352 mm at K = 8). `rollout_to_floor` reads Θ over the
first ``samplings`` start soils, then over further ones a batch of the simulator at a time (a part-filled
batch costs a full one), until the mean map's floor is at most ``max_floor_m`` or ``max_samplings`` have
been read. The result is the one `celebi.tasks.expected_rollout` gives over the start soils it read,
in their order (each draw rolls out in its own environment of a batch, so to rounding whichever batch
it shares): only the number of them is decided on the way.

Stopping on an estimated floor picks the K whose estimate first falls below the line, so the reported
floor is a slightly optimistic reading of it; a reading that stops at ``max_samplings`` above the line is
returned as it is and says so through its floor (`format_floor` marks it).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from celebi.errors import ConfigError
from celebi.perception.floor import reading_floor
from celebi.sim.batch import batch_size
from celebi.tasks.rollout import RolloutResult, _result, read_draws
from celebi.tasks.task import Task


def check_floor_reading(samplings: int, max_samplings: int, max_floor_m: float) -> None:
    """A clear error naming the field for a reading that cannot be made."""
    if samplings < 1:
        raise ConfigError(f"samplings = {samplings} must be at least 1")
    if max_samplings < samplings:
        raise ConfigError(f"max_samplings = {max_samplings} must lie in [samplings = {samplings}, ∞): "
                          "the reading starts from samplings and only adds to them")
    if not (np.isfinite(max_floor_m) and max_floor_m > 0.0):
        raise ConfigError(f"max_floor_m = {max_floor_m} must be a floor in metres, > 0")


def rollout_to_floor(task: Task, theta, sim, start: Callable[[int], np.ndarray], *, samplings: int,
                     max_samplings: int, max_floor_m: float,
                     tool_poses: np.ndarray | None = None) -> RolloutResult:
    """``theta`` rolled out from start soils ``start(0)``, ``start(1)``, … (see the module docstring):
    the first ``samplings`` of them, then a batch of ``sim`` at a time until the mean map's floor is at
    most ``max_floor_m`` or ``max_samplings`` are read. ``tool_poses``: the robot's timing instead of
    the skill's (`expected_rollout`). No gradient: this is a reading, not an optimiser's step."""
    check_floor_reading(samplings, max_samplings, max_floor_m)
    if tool_poses is not None:
        tool_poses = np.asarray(tool_poses, dtype=float)
        if tool_poses.ndim != 3 or tool_poses.shape[1:] != (4, 4) or len(tool_poses) < 2:
            raise ConfigError(f"tool_poses must have shape (T >= 2, 4, 4), got {tool_poses.shape}")
    t0 = time.perf_counter()
    step = max(1, batch_size(sim))
    starts = [start(k) for k in range(samplings)]
    plan, controls, first, maps, _ = read_draws(task, theta, sim, None, starts=starts, tool_poses=tool_poses)
    while len(maps) < max_samplings and _above(reading_floor(maps, sim.scene), max_floor_m):
        more = range(len(maps), min(len(maps) + step, max_samplings))
        _, _, _, extra, _ = read_draws(task, theta, sim, None, starts=[start(k) for k in more],
                                       tool_poses=tool_poses)
        maps = np.concatenate([maps, extra])
    loss, _ = task.loss(maps.mean(axis=0))
    return _result(task, plan, controls, first, maps, loss, None, t0, sim,
                   "ideal" if tool_poses is None else "planned")


def _above(floor_m: float | None, max_floor_m: float) -> bool:
    """Whether a reading needs more samplings: its floor is above the line (or unknown: one reading of
    an unmeasured resolution)."""
    return floor_m is None or floor_m > max_floor_m
