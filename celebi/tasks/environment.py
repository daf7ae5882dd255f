"""Environment samples: the exogenous variables S and N of the paper's causal model (Fig. 3).

A real dig never starts from exactly the same soil or tool pose. An `EnvironmentSample` draws,
from one integer seed, the three perturbations the do-interventions average over and the
optimisers are run under:

- particle sampling: the soil box re-sampled with another jitter seed (excavation), or every
  particle of a given start state moved by a small random offset (levelling, whose start is an
  excavation's end state and has no lattice to re-sample);
- the initial surface: a smooth random height field δ(x, y) of amplitude ``surface_amplitude_m``
  (two cosine waves of random direction and phase, longest wavelength the container's length),
  applied as z ← z + δ·z / z_top so the floor stays where it is and the column stretches;
- the tool start: the start position moved by up to ``tool_offset_m`` per axis.

The same seed gives the same sample on every machine, so every method of an experiment sees the
same environment for a given seed. ``None`` (no sample) is the task's nominal state, the one its
target was simulated from. An expected value over K readings (`celebi.tasks.rollout.expected_rollout`)
uses the K draws ``draw = 0 … K−1`` of a seed (`environment_draws`); draw 0 is the seed's sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import Field

from celebi.config_io import ConfigModel
from celebi.geometry import Pose


class EnvironmentNoise(ConfigModel):
    """How large the perturbations are (metres; ``particle_offset`` in lattice spacings)."""

    particle_offset: float = Field(0.25, ge=0.0, le=0.5)
    surface_amplitude_m: float = Field(0.001, ge=0.0, le=0.005)
    tool_offset_m: float = Field(0.002, ge=0.0, le=0.01)


@dataclass(frozen=True)
class EnvironmentSample:
    """One draw of S and N, reproducible from ``seed``."""

    seed: int
    noise: EnvironmentNoise = EnvironmentNoise()
    draw: int = 0

    def _rng(self, stream: int) -> np.random.Generator:
        key = [int(self.seed), stream] if self.draw == 0 else [int(self.seed), stream, int(self.draw)]
        return np.random.default_rng(key)

    def particles(self, initial: np.ndarray | None, scene) -> np.ndarray:
        """Perturbed start particles: ``initial`` (None: the scene's soil box) re-sampled, then the
        surface perturbed. ``scene`` is the simulator's `SceneConfig`."""
        from celebi.sim.sampling import sample_box  # the simulator is needed only to run a task

        soil, spacing = scene.soil, scene.lattice_spacing
        if initial is None:
            seed = int(self._rng(0).integers(2**31))
            x, _ = sample_box(soil.box_min, soil.box_max, spacing, soil.jitter, seed)
        else:
            offsets = self._rng(0).uniform(-1.0, 1.0, initial.shape) * self.noise.particle_offset * spacing
            x = np.asarray(initial, dtype=float) + offsets
        size = np.asarray(scene.container.size, dtype=float)
        x[:, :2] = np.clip(x[:, :2], 1e-6, size[:2] - 1e-6)
        x[:, 2] = np.maximum(x[:, 2], 1e-6)
        top = float(np.max(x[:, 2]))
        dz = self.surface(x[:, 0], x[:, 1], size[0]) * x[:, 2] / top
        x[:, 2] = np.clip(x[:, 2] + dz, 1e-6, size[2] - 1e-6)
        return x

    def surface(self, x: np.ndarray, y: np.ndarray, length_m: float) -> np.ndarray:
        """δ(x, y) (m): two cosine waves, wavelengths in [length/2, length], |δ| ≤ the amplitude."""
        rng = self._rng(1)
        field = np.zeros_like(np.asarray(x, dtype=float))
        for _ in range(2):
            angle, phase = rng.uniform(0, np.pi), rng.uniform(0, 2 * np.pi)
            k = 2 * np.pi / (length_m * rng.uniform(0.5, 1.0))
            field += np.cos(k * (np.cos(angle) * x + np.sin(angle) * y) + phase)
        return 0.5 * self.noise.surface_amplitude_m * field

    def tool_pose(self, pose: Pose) -> Pose:
        offset = self._rng(2).uniform(-1.0, 1.0, 3) * self.noise.tool_offset_m
        return Pose(tuple(np.asarray(pose.position) + offset), pose.rotvec)


def environment_draws(seed: int, count: int,
                      noise: EnvironmentNoise | None = None) -> list[EnvironmentSample]:
    """The ``count`` draws of ``seed`` an expected value averages over (draw 0 first)."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    noise = noise or EnvironmentNoise()
    return [EnvironmentSample(int(seed), noise, draw) for draw in range(count)]
