"""do-interventions in the simulator: the samples behind a causal map, and its cache.

For each θn and each β of the grid, Θ = reference with θn := β is rolled out from K environment
samples (`celebi.tasks.environment`: re-sampled particles, a perturbed surface, a shifted tool
start); the features of each result are one sample of λ | do(θn = β). The environment seeds
(``ENV_SEED_BASE + k``) are disjoint from the experiment seeds, so the map is not fitted to the
noise an optimisation then runs under.

A map depends on the task's start state, the skill configuration, the scene (material,
resolution, time step) and the ACE settings, and on nothing else (not on the target: features
are measured against the task's reference level), so excavate-1 … excavate-4 share one map.
`causal_map` stores it under that hash and reuses it.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from celebi.causal.ace import AceConfig, estimate_ace
from celebi.causal.maps import CausalMap
from celebi.tasks import Task, default_batch_size, make_simulator, rollout_many
from celebi.tasks.environment import EnvironmentNoise, EnvironmentSample
from celebi.tasks.sources import update_with_physics_sources

ENV_SEED_BASE = 10_000


def cache_dir() -> Path:
    """``$CELEBI_CACHE/causal`` (default ``~/.cache/celebi/causal``)."""
    return Path(os.environ.get("CELEBI_CACHE", Path.home() / ".cache" / "celebi")) / "causal"


def cache_key(task: Task, scene, config: AceConfig, noise: EnvironmentNoise, reference: np.ndarray) -> str:
    """Hash of everything the map depends on (start state, skill, scene, ACE settings, noise, and
    the source of every rollout: `celebi.tasks.sources`)."""
    h = hashlib.sha256()
    update_with_physics_sources(h)  # a simulator, skill or feature change: a new map
    start = task.initial_particles
    h.update(b"box" if start is None else np.ascontiguousarray(start, dtype=np.float64).tobytes())
    for part in (task.skill.config.model_dump_json(), scene.model_dump_json(), config.model_dump_json(),
                 noise.model_dump_json(), json.dumps(np.asarray(reference, float).tolist()),
                 task.spec.features.model_dump_json(), task.spec.height_map.model_dump_json(),
                 repr(task.spec.reference_m)):
        h.update(part.encode())
    return h.hexdigest()[:16]


def sample_interventions(task: Task, sim, config: AceConfig, reference: np.ndarray,
                         noise: EnvironmentNoise, progress: bool = True) -> np.ndarray:
    """(P, B, K, M) features of every do(θn = β) rollout; NaN where a feature does not exist. The
    rollouts go through `rollout_many`: a batch simulator runs them ``n_envs`` at a time."""
    params = task.skill.param_names
    names = type(task.target_features()).NAMES
    out = np.full((len(params), len(config.betas), config.samples, len(names)), np.nan)
    cells, thetas, envs = [], [], []
    for k in range(config.samples):          # outer: one soil settling per environment sample
        env = EnvironmentSample(ENV_SEED_BASE + k, noise)
        for n in range(len(params)):
            for b, beta in enumerate(config.betas):
                theta = np.array(reference, dtype=float)
                theta[n] = beta
                cells.append((n, b, k))
                thetas.append(theta)
                envs.append(env)
    with tqdm(total=len(cells), desc=f"do-interventions {task.name}", unit="rollout",
              disable=not progress) as bar:
        def record(i, result) -> None:
            out[cells[i]] = result.features.as_array()
            bar.update()

        rollout_many(task, thetas, envs, sim=sim, on_result=record)
    return out


def causal_map(task: Task, *, sim=None, config: AceConfig | None = None,
               noise: EnvironmentNoise | None = None, reference=None, directory: Path | None = None,
               recompute: bool = False,
               progress: bool = True) -> CausalMap:
    """The causal map of ``task``: loaded from the cache when it exists, else estimated and stored."""
    from celebi.sim import load_scene

    config = config or AceConfig()
    noise = noise or EnvironmentNoise()
    reference = np.zeros(task.skill.n_params) if reference is None else np.asarray(reference, float)
    scene = sim.scene if sim is not None else load_scene(task.scene_path())
    key = cache_key(task, scene, config, noise, reference)
    path = (directory or cache_dir()) / f"{task.skill.name}-{key}.json"
    if path.is_file() and not recompute:
        cached = CausalMap.load(path)
        cached.task = task.name
        return cached
    if sim is None:  # a batch of the map's rollouts at a time (`default_batch_size`)
        n_rollouts = len(task.skill.param_names) * len(config.betas) * config.samples
        n_envs = default_batch_size(n_rollouts, task.n_particles(scene))
        sim = make_simulator(task, scene=scene, n_envs=n_envs)
    t0 = time.perf_counter()
    samples = sample_interventions(task, sim, config, reference, noise, progress)
    features = list(type(task.target_features()).NAMES)
    result = CausalMap(task=task.name, skill=task.skill.name, params=list(task.skill.param_names),
                       features=features, config=config, estimate=estimate_ace(samples, config, features),
                       key=key, reference_theta=reference.tolist(), wall_time_s=time.perf_counter() - t0,
                       rollouts=int(np.prod(samples.shape[:3])))
    result.save(path)
    return result
