"""Run a skill of a task in the simulator and measure it: height map, features, loss, and dL/dΘ.

`rollout` is the forward pass the CLI and the task generator use; `rollout_with_grad` also runs
the simulator's reverse pass and chains dL/dh → dL/dx (height-map VJP) → dL/dU (simulator) →
dL/dΘ (skill Jacobian), which is the gradient the optimisers consume.

`expected_rollout` is the same over K environment draws (`celebi.tasks.environment`): the soil
sampled K ways (and, with the noise on, K slightly different surfaces and tool starts). It
measures the **mean height map** of the K results — the loss, the features and the gradient are
those of the mean map, so the sampling noise averages out of the number that decides — and
reports the spread of the K losses and the floor of the mean map (`celebi.perception.floor`).
A single rollout's floor is the one `celebi perception bench` measured at its resolution.

Every rollout may start from an explicit soil (``starts``: particles, one per draw — the closed
loop's model restarts from a reconstruction of the measured soil) instead of the task's, and may
move the tool along a given timing (``tool_poses``: container-frame tool poses at the simulator's
control step, e.g. FK of the robot's planned joint trajectory resampled by
`celebi.sim.kinematics.resample_indices`) instead of the skill's ideal controls. The loop's
predictions and optimiser, the experiments and the CLI all roll out through this one function.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from celebi.errors import ConfigError
from celebi.features import ExcavationFeatures, LevellingFeatures
from celebi.geometry import Pose
from celebi.perception.floor import reading_floor
from celebi.sim.kinematics import controls_from_poses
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
    timing: str = "ideal"  # the skill's own controls, or "planned": given tool poses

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
            "timing": self.timing,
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


def reset_to(task: Task, sim, env: EnvironmentSample | None, tool_pose=None, start=None) -> None:
    """The task's start soil (settled; ``start``: these particles instead), perturbed by ``env``
    (None: unperturbed), and the tool at ``tool_pose`` (moved by ``env``'s tool offset)."""
    particles = task.initial_particles if start is None else start
    if env is None:
        sim.reset(particles=particles, tool_pose=tool_pose)
    else:  # a perturbed soil and tool start (celebi.tasks.environment)
        sim.reset(particles=env.particles(particles, sim.scene),
                  tool_pose=None if tool_pose is None else env.tool_pose(tool_pose))


def read_starts(task: Task, sim, envs: Sequence[EnvironmentSample | None]) -> np.ndarray:
    """The task's settled start soil from each draw, read with the task's surface (K, nx, ny)."""
    maps = []
    for env in envs:
        reset_to(task, sim, env)
        maps.append(task.height_map.heights(sim.particles()))
    return np.stack(maps)


def _run(task: Task, theta, sim, requires_grad: bool, env: EnvironmentSample | None = None, start=None,
         tool_poses: np.ndarray | None = None):
    plan = task.skill.plan(theta)
    controls = plan.controls()
    if tool_poses is None:
        reset_to(task, sim, env, plan.start, start)
        rows = controls.controls
    else:
        reset_to(task, sim, env, Pose.from_matrix(tool_poses[0]), start)
        rows = controls_from_poses(tool_poses)
    state = sim.run(rows, requires_grad=requires_grad)
    return plan, controls, np.asarray(state.x, dtype=np.float64)


def _draws(envs, starts) -> list[tuple[EnvironmentSample | None, np.ndarray | None]]:
    """(environment, start soil) per draw: ``starts`` (if given) one per draw, ``envs`` one per draw
    or a single one for all."""
    envs = [None] if envs is None else list(envs)
    if starts is None:
        return [(env, None) for env in envs]
    starts = list(starts)
    if len(envs) == 1:
        envs = envs * len(starts)
    if len(envs) != len(starts):
        raise ConfigError(f"{len(envs)} environment draws for {len(starts)} start soils: give one per "
                          "start, or one for all")
    return list(zip(envs, starts, strict=True))


def read_draws(task: Task, theta, sim, envs: Sequence[EnvironmentSample | None] | None,
               with_vjp: bool = False, *, starts=None, tool_poses: np.ndarray | None = None):
    """``theta`` rolled out from each draw (``starts``: their start soils) and read with the task's
    surface: (plan, controls, the first draw's particles, the maps (K, nx, ny), and with
    ``with_vjp`` each map's VJP, which leaves the tape of the last draw on the simulator)."""
    surface = task.height_map
    plan = controls = first = None
    maps, vjps = [], []
    for env, start in _draws(envs, starts):
        plan, controls, x = _run(task, theta, sim, requires_grad=with_vjp, env=env, start=start,
                                 tool_poses=tool_poses)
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


def expected_rollout(task: Task, theta, envs: Sequence[EnvironmentSample | None] | None = None, sim=None,
                     with_grad: bool = False, *, starts: Sequence[np.ndarray] | None = None,
                     tool_poses: np.ndarray | None = None) -> RolloutResult:
    """``theta`` rolled out from each draw and measured on the mean height map (see the module
    docstring); with ``with_grad`` also d(loss of the mean map)/dΘ.

    The draws: ``envs`` (None: the task's nominal start), and with ``starts`` the start soils they
    perturb (one per draw) instead of the task's. ``tool_poses`` (T, 4, 4): the tool moves through
    these container-frame poses, one per control step, instead of the skill's ideal controls (no
    gradient then: the timing is not a function of Θ the simulator sees).

    The gradient of the mean map's loss needs dL/dh̄ before any draw's reverse pass, so with
    more than one draw the draws are first run forward, then again with the tape and reversed
    (2K forward and K reverse passes).
    """
    draws = _draws(envs, starts)
    if not draws:
        raise ConfigError("expected_rollout needs at least one environment draw (None: the nominal start)")
    if tool_poses is not None:
        tool_poses = np.asarray(tool_poses, dtype=float)
        if with_grad:
            raise ConfigError("a rollout along given tool poses has no dL/dΘ: use the skill's own timing")
        if tool_poses.ndim != 3 or tool_poses.shape[1:] != (4, 4) or len(tool_poses) < 2:
            raise ConfigError(f"tool_poses must have shape (T >= 2, 4, 4), got {tool_poses.shape}")
    t0 = time.perf_counter()
    sim = sim if sim is not None else make_simulator(task)
    envs, starts = [d[0] for d in draws], None if starts is None else [d[1] for d in draws]
    single = len(draws) == 1
    plan, controls, first, maps, vjps = read_draws(task, theta, sim, envs, with_vjp=with_grad and single,
                                                   starts=starts, tool_poses=tool_poses)
    heights = maps.mean(axis=0)
    loss, dL_dh = task.loss(heights)
    grad_theta = None
    if with_grad:
        grad_theta = np.zeros(task.skill.n_params)
        for k, env in enumerate(envs):
            if single:
                vjp = vjps[0]
            else:  # again, on the tape this time
                _, _, _, _, (vjp,) = read_draws(task, theta, sim, [env], with_vjp=True,
                                                starts=None if starts is None else [starts[k]])
            grads = sim.backward(vjp(dL_dh / len(envs)))
            grad_theta += controls.chain(np.asarray(grads.controls, dtype=np.float64))
    return RolloutResult(
        task=task.name, theta=plan.theta, physical=task.skill.physical(plan.theta),
        waypoints=plan.waypoints(), controls=controls, particles=first, heights=heights,
        features=task.features(heights), loss=loss, wall_time_s=time.perf_counter() - t0,
        grad_theta=grad_theta, samplings=len(envs), timing="ideal" if tool_poses is None else "planned",
        sample_losses=np.array([task.loss(h)[0] for h in maps]), floor_m=reading_floor(maps, sim.scene),
    )
