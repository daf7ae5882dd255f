"""Shared fixtures for simulator tests: one CPU/float64/single-thread Taichi runtime, tiny scenes.

Single-threaded float64 makes every rollout bit-reproducible and gradients checkable against
finite differences. Simulators are module-scoped: building one compiles its kernels.
"""

from __future__ import annotations

import numpy as np
import pytest

from celebi.sim import SceneConfig, Simulator, scene_from_dict

RUNTIME = dict(arch="cpu", precision="f64", deterministic=True)


def tiny_scene(**sections) -> SceneConfig:
    """A 8 × 4 × 6 cm container with 3 cm of soil (about 800 particles); ``sections`` override fields."""
    base = {
        "container": {"size": [0.08, 0.04, 0.06]},
        "soil": {"box_min": [0.0, 0.0, 0.0], "box_max": [0.08, 0.04, 0.03], "particles_per_cell": 8},
        "grid": {"dx": 0.01},
        "tool": {
            "blade_width": 0.02,
            "blade_length": 0.04,
            "thickness": 0.004,
            "wall_height": 0.01,
            "position": [0.02, 0.02, 0.045],
        },
        "time": {"dt": 0.01, "substeps": 20},
        "solver": {"free_air_skip": False},
    }
    for name, values in sections.items():
        base[name] = {**base.get(name, {}), **values}
    return scene_from_dict(base)


def make_sim(scene: SceneConfig, **kwargs) -> Simulator:
    return Simulator(scene, **{**RUNTIME, **kwargs})  # e.g. precision="f32" overrides RUNTIME's


def surface_heights(x: np.ndarray, size_xy, cell: float) -> np.ndarray:
    """Highest particle per (x, y) cell; NaN where a cell holds no particle."""
    nx, ny = int(round(size_xy[0] / cell)), int(round(size_xy[1] / cell))
    ix = np.clip((x[:, 0] / cell).astype(int), 0, nx - 1)
    iy = np.clip((x[:, 1] / cell).astype(int), 0, ny - 1)
    h = np.full(nx * ny, np.nan)
    np.fmax.at(h, ix * ny + iy, x[:, 2])
    return h.reshape(nx, ny)


@pytest.fixture(scope="module")
def tiny_sim():
    sim = make_sim(tiny_scene())
    yield sim
    sim.close()
