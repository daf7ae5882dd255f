"""Differentiable MLS-MPM simulation of sand moved by a rigid shovel in a container (Taichi).

Scenes (`celebi.sim.config`) load without Taichi; the simulator and the runtime import it on first
use (PEP 562), so a process that only reads scenes — an agent, the CLI's help — stays light.
"""

from importlib import import_module

from celebi.sim.batch import batch_size
from celebi.sim.config import SceneConfig, load_scene, scene_from_dict, with_overrides

_LAZY = {
    "ensure_runtime": "celebi.sim.runtime",
    "RunStats": "celebi.sim.simulator",
    "SimGradients": "celebi.sim.simulator",
    "SimState": "celebi.sim.simulator",
    "Simulator": "celebi.sim.simulator",
}

__all__ = ["SceneConfig", "batch_size", "load_scene", "scene_from_dict", "with_overrides", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'celebi.sim' has no attribute {name!r}")
