"""Compiled kernels handed from a closed simulator to the next one of the same layout.

Taichi compiles the kernels of every `MPMKernels` instance anew within a process: three tiny-scene
simulators built one after the other, each closed before the next, took 28.7, 28.1 and 25.5 s to
build with a cold cache, and 2.9 s each in the next process (its offline cache is written when a
process ends, and a new instance's fields are a new field tree). A long-lived process — a test
worker, an optimiser, a notebook — so paid the compiler for every simulator. A closed simulator's
`MPMKernels` (kernels and fields) waits here instead of being destroyed, and the next simulator
with the same layout takes it: same compiled code; its fields are set by `Simulator` as on any
`reset` of a simulator that ran before.

At most `MAX_IDLE` instances wait (the oldest is destroyed first); `clear` frees them all.
"""

from __future__ import annotations

import json
import os

from celebi.sim.config import SceneConfig
from celebi.sim.kernels import MPMKernels
from celebi.sim.runtime import current_runtime

MAX_IDLE = 4

_idle: list[tuple[tuple, MPMKernels]] = []  # (layout key, kernels), oldest first


def layout_key(scene: SceneConfig, n_particles: int, dtype, generation: int, n_envs: int = 1) -> tuple:
    """What `MPMKernels` compiles in (`MPMKernels.compiled_scene`, the particle count, the
    precision, the batch size) and the Taichi runtime it lives in."""
    data = MPMKernels.compiled_scene(scene)
    scatter = os.environ.get("CELEBI_SCATTER", "auto")  # compiled in (`celebi.sim.mpm.storage.scatter_mode`)
    return generation, int(n_particles), str(dtype), int(n_envs), scatter, json.dumps(data, sort_keys=True)


def _drop_dead() -> int | None:
    """Forget idle instances of an older Taichi runtime (their fields died with it); the live
    runtime's generation, or None."""
    live = current_runtime()
    generation = None if live is None else live.generation
    _idle[:] = [(key, k) for key, k in _idle if key[0] == generation]
    return generation


def acquire(scene: SceneConfig, n_particles: int, dtype, n_envs: int = 1) -> tuple[tuple, MPMKernels]:
    """``(key, kernels)`` for a new simulator of ``n_envs`` environments in the live runtime: an
    idle instance of the same layout, or a new one."""
    key = layout_key(scene, n_particles, dtype, _drop_dead(), n_envs)
    for i, (idle_key, kernels) in enumerate(_idle):
        if idle_key == key:
            del _idle[i]
            kernels.scene = scene
            return key, kernels
    return key, MPMKernels(scene, n_particles, dtype, n_envs)


def release(key: tuple, kernels: MPMKernels) -> None:
    """Put a closed simulator's kernels back (if their runtime is still the live one); destroy the
    oldest idle ones beyond `MAX_IDLE`."""
    if _drop_dead() != key[0]:
        return
    _idle.append((key, kernels))
    while len(_idle) > MAX_IDLE:
        _, oldest = _idle.pop(0)
        oldest.destroy()


def clear() -> None:
    """Destroy every idle instance (frees their fields)."""
    _drop_dead()
    while _idle:
        _, kernels = _idle.pop()
        kernels.destroy()
