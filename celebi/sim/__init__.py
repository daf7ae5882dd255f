"""Differentiable MLS-MPM simulation of sand moved by a rigid shovel in a container (Taichi)."""

from celebi.sim.config import SceneConfig, load_scene, scene_from_dict, with_overrides
from celebi.sim.runtime import ensure_runtime
from celebi.sim.simulator import RunStats, SimGradients, SimState, Simulator

__all__ = [
    "RunStats",
    "SceneConfig",
    "SimGradients",
    "SimState",
    "Simulator",
    "ensure_runtime",
    "load_scene",
    "scene_from_dict",
    "with_overrides",
]
