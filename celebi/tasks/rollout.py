"""Run a skill of a task in the simulator and measure it: height map, features, loss, and dL/dΘ.

`rollout` is the forward pass the CLI and the task generator use; `rollout_with_grad` also runs
the simulator's reverse pass and chains dL/dh → dL/dx (height-map VJP) → dL/dU (simulator) →
dL/dΘ (skill Jacobian), which is the gradient the optimisers consume.

`expected_rollout` is the same over K environment draws (`celebi.tasks.environment`): the soil
sampled K ways (and, with the noise on, K slightly different surfaces and tool starts). It
measures the **mean height map** of the K results — the loss, the features and the gradient are
those of the mean map, so the sampling noise averages out of the number that decides — and
reports the spread of the K losses and the floor of the mean map (`celebi.perception.floor`).
A single rollout's floor is the one `celebi bench heightmap` measured at its resolution.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from celebi.errors import ConfigError
from celebi.features import ExcavationFeatures, LevellingFeatures
from celebi.perception.floor import reading_floor
from celebi.skills import ControlSequence, WaypointPath
from celebi.tasks.environment import EnvironmentSample
from celebi.tasks.task import Task


@dataclass
class RolloutResult:
    """What one rollout (or an expected rollout over ``samplings`` draws) produced, in the container
    frame (metres). ``particles`` are the first draw's; ``heights`` the mean map; ``loss`` its loss."""

    task: str
    theta: np.ndarray
    physical: dict[str, float]
    waypoints: WaypointPath
    controls: ControlSequence
    particles: np.ndarray
    heights: np.ndarray
    features: ExcavationFeatures | LevellingFeatures
    loss: float
    wall_time_s: float
    grad_theta: np.ndarray | None = field(default=None)
    samplings: int = 1
    sample_losses: np.ndarray | None = field(default=None)
    floor_m: float | None = None

    @property
    def loss_spread_m(self) -> float:
        """Standard deviation of the draws' own losses (0 for one draw)."""
        if self.sample_losses is None or len(self.sample_losses) < 2:
            return 0.0
        return float(np.std(self.sample_losses, ddof=1))

    def summary(self) -> dict:
        return {
            "task": self.task,
            "theta": self.theta.tolist(),
            "physical": self.physical,
            "loss_m": self.loss,
            "floor_m": self.floor_m,
            "samplings": self.samplings,
            "loss_spread_m": self.loss_spread_m,
            "horizon_steps": self.controls.horizon,
            "stage_steps": dict(zip(self.controls.stage_names, self.controls.steps, strict=True)),
            "n_particles": int(self.particles.shape[0]),
            "wall_time_s": self.wall_time_s,
            "grad_theta": None if self.grad_theta is None else self.grad_theta.tolist(),
        }


def make_simulator(task: Task, *, arch: str = "auto", precision: str = "f32", deterministic: bool = False,
                   scene=None):
    """A simulator of the task's scene holding the task's particles (``scene`` overrides the scene).

    ``deterministic`` runs Taichi's CPU backend on one thread (bit-reproducible, slower); the task
    targets were generated that way.
    """
    from celebi.sim import Simulator, load_scene

    scene = scene if scene is not None else load_scene(task.scene_path())
    return Simulator(scene, particles=task.initial_particles, particle_volume=task.spec.particle_volume_m3,
                     arch=arch, precision=precision, deterministic=deterministic)


def reset_to(task: Task, sim, env: EnvironmentSample | None, tool_pose=None) -> None:
    """The task's start soil (settled), perturbed by ``env`` (None: the nominal start), and the
    tool at ``tool_pose`` (moved by ``env``'s tool offset)."""
    if env is None:
        sim.reset(particles=task.initial_particles, tool_pose=tool_pose)
    else:  # a perturbed soil and tool start (celebi.tasks.environment)
        sim.reset(particles=env.particles(task.initial_particles, sim.scene),
                  tool_pose=None if tool_pose is None else env.tool_pose(tool_pose))


def read_starts(task: Task, sim, envs: Sequence[EnvironmentSample | None]) -> np.ndarray:
    """The task's settled start soil from each draw, read with the task's surface (K, nx, ny)."""
    maps = []
    for env in envs:
        reset_to(task, sim, env)
        maps.append(task.height_map.heights(sim.particles()))
    return np.stack(maps)


def _run(task: Task, theta, sim, requires_grad: bool, env: EnvironmentSample | None = None):
    plan = task.skill.plan(theta)
    controls = plan.controls()
    reset_to(task, sim, env, plan.start)
    state = sim.run(controls.controls, requires_grad=requires_grad)
    return plan, controls, np.asarray(state.x, dtype=np.float64)


def read_draws(task: Task, theta, sim, envs: Sequence[EnvironmentSample | None], with_vjp: bool = False):
    """``theta`` rolled out from each draw and read with the task's surface: (plan, controls, the
    first draw's particles, the maps (K, nx, ny), and with ``with_vjp`` each map's VJP, which
    leaves the tape of the last draw on the simulator)."""
    surface = task.height_map
    plan = controls = first = None
    maps, vjps = [], []
    for env in envs:
        plan, controls, x = _run(task, theta, sim, requires_grad=with_vjp, env=env)
        first = x if first is None else first
        if with_vjp:
            h, vjp = surface.heights_and_vjp(x)
            vjps.append(vjp)
        else:
            h = surface.heights(x)
        maps.append(h)
    return plan, controls, first, np.stack(maps), vjps


def rollout(task: Task, theta, sim=None, env: EnvironmentSample | None = None) -> RolloutResult:
    """Simulate ``theta`` on ``task`` (building a simulator unless one is given) and measure it;
    ``env`` perturbs the start (default: the task's nominal start)."""
    return expected_rollout(task, theta, [env], sim=sim)


def rollout_with_grad(task: Task, theta, sim=None, env: EnvironmentSample | None = None) -> RolloutResult:
    """`rollout` plus dL/dΘ through the simulator (step counts held constant)."""
    return expected_rollout(task, theta, [env], sim=sim, with_grad=True)


def expected_rollout(task: Task, theta, envs: Sequence[EnvironmentSample | None], sim=None,
                     with_grad: bool = False) -> RolloutResult:
    """``theta`` rolled out from each of ``envs`` and measured on the mean height map (see the
    module docstring); with ``with_grad`` also d(loss of the mean map)/dΘ.

    The gradient of the mean map's loss needs dL/dh̄ before any draw's reverse pass, so with
    more than one draw the draws are first run forward, then again with the tape and reversed
    (2K forward and K reverse passes).
    """
    envs = list(envs)
    if not envs:
        raise ConfigError("expected_rollout needs at least one environment draw (None: the nominal start)")
    t0 = time.perf_counter()
    sim = sim if sim is not None else make_simulator(task)
    single = len(envs) == 1
    plan, controls, first, maps, vjps = read_draws(task, theta, sim, envs, with_vjp=with_grad and single)
    heights = maps.mean(axis=0)
    loss, dL_dh = task.loss(heights)
    grad_theta = None
    if with_grad:
        grad_theta = np.zeros(task.skill.n_params)
        for env in envs:
            if single:
                vjp = vjps[0]
            else:  # again, on the tape this time
                _, _, _, _, (vjp,) = read_draws(task, theta, sim, [env], with_vjp=True)
            grads = sim.backward(vjp(dL_dh / len(envs)))
            grad_theta += controls.chain(np.asarray(grads.controls, dtype=np.float64))
    return RolloutResult(
        task=task.name, theta=plan.theta, physical=task.skill.physical(plan.theta),
        waypoints=plan.waypoints(), controls=controls, particles=first, heights=heights,
        features=task.features(heights), loss=loss, wall_time_s=time.perf_counter() - t0,
        grad_theta=grad_theta, samplings=len(envs),
        sample_losses=np.array([task.loss(h)[0] for h in maps]), floor_m=reading_floor(maps, sim.scene),
    )
