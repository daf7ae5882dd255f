"""An execution replayed on the model: its start soils, its controls, and the loss of its mean map.

The model's start soil is rebuilt from the measured ``heights_before`` the way the loop's model
rebuilds it (`celebi.perception.reconstruct.reconstruct_fixed_count`, at the simulator's particle
count, since another count recompiles every kernel), ``samplings`` ways; the tool follows the
executed path (`celebi.sim.kinematics.controls_from_poses`). The loss is the task yardstick's: the
mean L1 (m) between the measured ``heights_after`` and the **mean** of the K simulated surfaces
(`SoilSurface.of_scene`, the definition every loss of Celebi reads), so the sampling noise averages
out of the number the fit descends. Its gradient with respect to every soil parameter chains
dL/dh̄ → dL/dx (the surface's VJP) → the simulator's reverse pass (`SimGradients.material`,
`SimGradients.friction`); with K > 1 the draws are run forward first (dL/dh̄ needs the mean), then
again on the tape and reversed, as `celebi.tasks.rollout.expected_rollout` does — unless the
gradient's draws (all K, or the first few: ``gradient_draws``) run in one launch, which then runs
last, on its tape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from celebi.errors import ConfigError, SimulationError
from celebi.geometry import Pose
from celebi.identify.execution import Execution
from celebi.identify.parameters import gradient_of
from celebi.perception.loss import l1_loss
from celebi.perception.reconstruct import particles_from_height_map, reconstruct_fixed_count
from celebi.perception.surface import SoilSurface
from celebi.sim.batch import batch_size
from celebi.sim.kinematics import controls_from_poses

#: the seeds of an execution's K reconstructions are seed + SEED_STRIDE · k
SEED_STRIDE = 1000


def natural_count(execution: Execution, scene, seed: int = 0) -> int:
    """Particles the scene's sampling puts under ``execution``'s measured start surface."""
    return len(particles_from_height_map(execution.heights_before, execution.grid, dx=scene.grid.dx,
                                         particles_per_cell=scene.soil.particles_per_cell,
                                         jitter=scene.soil.jitter, seed=seed))


@dataclass
class Evaluation:
    """One execution on the model at some parameters: the mean L1 ``loss`` (m), the K simulated
    maps, and with a gradient dL/d(parameter) in physical units."""

    loss: float
    maps: np.ndarray
    gradient: dict[str, float] | None = None

    @property
    def mean_map(self) -> np.ndarray:
        return self.maps.mean(axis=0)


class ExecutionModel:
    """``execution`` on a simulator of ``scene`` with ``n_particles`` particles, read ``samplings``
    ways (reconstructions from seeds ``seed + 1000 k``)."""

    def __init__(self, execution: Execution, scene, n_particles: int, samplings: int = 1, seed: int = 0):
        if abs(execution.dt_s - scene.time.dt) > 1e-9:
            raise ConfigError(f"execution {execution.name!r}: its tool poses are {execution.dt_s} s apart "
                              f"but the model steps {scene.time.dt} s (time.dt); resample the path at the "
                              "model's step")
        size = scene.container.size
        (x0, y0), (ex, ey) = execution.grid.origin, execution.grid.extent
        if x0 < -1e-9 or y0 < -1e-9 or x0 + ex > size[0] + 1e-9 or y0 + ey > size[1] + 1e-9:
            raise ConfigError(f"execution {execution.name!r}: its height-map grid ({x0}..{x0 + ex}, "
                              f"{y0}..{y0 + ey}) m lies outside the model's container {size[:2]} m")
        if samplings < 1:
            raise ConfigError(f"samplings must be >= 1, got {samplings}")
        self.execution, self.scene = execution, scene
        self.surface = SoilSurface.of_scene(scene, execution.grid)
        self.starts = [reconstruct_fixed_count(execution.heights_before, execution.grid, scene, n_particles,
                                               seed + SEED_STRIDE * k) for k in range(samplings)]
        self.pose0 = Pose.from_matrix(execution.tool_poses[0])
        self.controls = controls_from_poses(execution.tool_poses)

    def _evaluate_batch(self, sim, with_grad: bool, names: tuple[str, ...], starts: list[np.ndarray],
                        draws: int) -> Evaluation:
        """`evaluate` on a batch simulator: the starts ``n_envs`` at a time (a last, partial batch
        holds the spare environments). When the gradient's ``draws`` fit in the first batch, that
        batch runs last and on its tape (the mean map's dL/dh is known before its reverse pass); else
        every batch runs forward first and the gradient's again with the tape."""
        B = batch_size(sim)
        chunks = [range(i, min(i + B, len(starts))) for i in range(0, len(starts), B)]
        one_pass = with_grad and draws <= B

        def run(chunk, requires_grad):
            sim.reset(particles=[starts[k] for k in chunk], tool_pose=self.pose0)
            states = sim.run_batch([self.controls] * len(chunk), requires_grad=requires_grad)
            failed = [e for e in sim.env_errors[: len(chunk)] if e is not None]
            if failed:
                raise SimulationError(f"execution {self.execution.name!r}: {failed[0]}")
            return [np.asarray(st.x, dtype=np.float64) for st in states]

        maps: list[np.ndarray | None] = [None] * len(starts)
        taped_vjps = []
        for chunk in (chunks[1:] + chunks[:1]) if one_pass else chunks:
            taped = one_pass and chunk is chunks[0]
            for k, x in zip(chunk, run(chunk, taped), strict=True):
                if taped:
                    maps[k], vjp = self.surface.heights_and_vjp(x)
                    taped_vjps.append(vjp)
                else:
                    maps[k] = self.surface.heights(x)
        maps = np.stack(maps)
        loss, dL_dh = l1_loss(maps.mean(axis=0), self.execution.heights_after)
        if not with_grad:
            return Evaluation(loss, maps)
        gradient = dict.fromkeys(names, 0.0)
        for chunk in chunks:
            wanted = [k for k in chunk if k < draws]
            if not wanted:
                break
            vjps = (taped_vjps if one_pass
                    else [self.surface.heights_and_vjp(x)[1] for x in run(chunk, True)])
            for grads in sim.backward_batch([vjps[i](dL_dh / draws) for i in range(len(wanted))]):
                for name in names:
                    gradient[name] += gradient_of(grads, name)
        return Evaluation(loss, maps, gradient)

    def simulate(self, sim, start: np.ndarray, requires_grad: bool = False) -> np.ndarray:
        """The final particles of the executed path from soil ``start`` (settled under ``sim``'s soil)."""
        sim.reset(particles=start, tool_pose=self.pose0)
        return np.asarray(sim.run(self.controls, requires_grad=requires_grad).x, dtype=np.float64)

    def evaluate(self, sim, with_grad: bool = False, names: tuple[str, ...] = (),
                 starts: list[np.ndarray] | None = None, gradient_draws: int | None = None) -> Evaluation:
        """The loss of the mean simulated map against the measured one (and dL/d``names``). A batch
        simulator runs the starts ``n_envs`` together (`_evaluate_batch`).

        ``gradient_draws``: the gradient from the first that many starts only (None: all) — the loss
        reads every start, the gradient is the mean of those draws' dL/dθ at the mean map's dL/dh:
        an estimate of the whole mean's gradient at the cost of fewer reverse passes, for a fit whose
        decisions need a lower floor than its steps."""
        starts = self.starts if starts is None else starts
        draws = len(starts) if gradient_draws is None else gradient_draws
        if not 1 <= draws <= len(starts):
            raise ConfigError(f"gradient_draws must lie in [1, {len(starts)}] (the starts read), got {draws}")
        if batch_size(sim) > 1:
            return self._evaluate_batch(sim, with_grad, names, starts, draws)
        one_pass = with_grad and draws == 1  # the gradient's one draw runs last, on its tape
        maps: list[np.ndarray | None] = [None] * len(starts)
        taped_vjp = None
        for k in [*range(1, len(starts)), 0] if one_pass else range(len(starts)):
            x = self.simulate(sim, starts[k], requires_grad=one_pass and k == 0)
            if one_pass and k == 0:
                maps[k], taped_vjp = self.surface.heights_and_vjp(x)
            else:
                maps[k] = self.surface.heights(x)
        maps = np.stack(maps)
        loss, dL_dh = l1_loss(maps.mean(axis=0), self.execution.heights_after)
        if not with_grad:
            return Evaluation(loss, maps)
        gradient = dict.fromkeys(names, 0.0)
        for k in range(draws):
            if one_pass:
                vjp = taped_vjp
            else:  # again, on the tape this time
                _, vjp = self.surface.heights_and_vjp(self.simulate(sim, starts[k], requires_grad=True))
            grads = sim.backward(vjp(dL_dh / draws))
            for name in names:
                gradient[name] += gradient_of(grads, name)
        return Evaluation(loss, maps, gradient)
