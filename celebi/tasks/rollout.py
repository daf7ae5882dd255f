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
from celebi.sim.batch import batch_size
from celebi.sim.kinematics import controls_from_poses
from celebi.skills import ControlSequence, WaypointPath
from celebi.tasks.environment import EnvironmentSample
from celebi.tasks.task import Task

BATCH_SIZES = (1, 2, 4, 8, 16)  # the batch layouts `default_batch_size` chooses from (each compiles once)
MAX_BATCH = 8
BATCH_PARTICLES = 12_000  # particles in all beyond which a bigger batch gains little on a CPU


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
    untaped_forwards: int = 0  # forward passes run only to learn the mean map before the taped ones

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
                   scene=None, n_envs: int = 1):
    """A simulator of the task's scene holding the task's particles (``scene`` overrides the scene),
    with ``n_envs`` environments (a batch: `rollout_many` and `expected_rollout` run their draws
    ``n_envs`` at a time).

    ``deterministic`` runs Taichi's CPU backend on one thread (bit-reproducible, slower); the task
    targets were generated that way.
    """
    from celebi.sim import Simulator, load_scene

    scene = scene if scene is not None else load_scene(task.scene_path())
    return Simulator(scene, particles=task.initial_particles, particle_volume=task.spec.particle_volume_m3,
                     arch=arch, precision=precision, deterministic=deterministic, n_envs=n_envs)


def default_batch_size(n_rollouts: int, n_particles: int, max_envs: int = MAX_BATCH) -> int:
    """The batch for ``n_rollouts`` rollouts of a scene of ``n_particles``: the smallest of the
    compiled sizes (`BATCH_SIZES`: a few layouts, each compiled once) that holds them all, at most
    ``max_envs`` and about `BATCH_PARTICLES` particles in all (docs/benchmarks.md, "Batches of
    environments": the speed-up levels off beyond it on a CPU)."""
    cap = max(1, min(max_envs, BATCH_PARTICLES // max(1, n_particles)))
    fits = [b for b in BATCH_SIZES if b <= cap]
    return next((b for b in fits if b >= n_rollouts), fits[-1])


def _draw_start(task: Task, sim, env: EnvironmentSample | None, tool_pose, start):
    """(particles, tool pose) a draw starts from: the task's start soil (``start``: these particles
    instead) perturbed by ``env`` (None: unperturbed), and ``tool_pose`` moved by ``env``'s offset."""
    particles = task.initial_particles if start is None else start
    if env is None:
        return particles, tool_pose
    return env.particles(particles, sim.scene), None if tool_pose is None else env.tool_pose(tool_pose)


def reset_to(task: Task, sim, env: EnvironmentSample | None, tool_pose=None, start=None) -> None:
    """The task's start soil (settled; ``start``: these particles instead), perturbed by ``env``
    (None: unperturbed), and the tool at ``tool_pose`` (moved by ``env``'s tool offset)."""
    particles, pose = _draw_start(task, sim, env, tool_pose, start)
    sim.reset(particles=particles, tool_pose=pose)


def read_starts(task: Task, sim, envs: Sequence[EnvironmentSample | None]) -> np.ndarray:
    """The task's settled start soil from each draw, read with the task's surface (K, nx, ny)."""
    maps, B = [], batch_size(sim)
    if B > 1:  # settled together, B at a time (a last, partial batch holds the spare environments)
        for lo in range(0, len(envs), B):
            chunk = [_draw_start(task, sim, env, None, None)[0] for env in envs[lo : lo + B]]
            sim.reset(particles=chunk)
            maps += [task.height_map.heights(sim.particles(e)) for e in range(len(chunk))]
        return np.stack(maps)
    for env in envs:
        reset_to(task, sim, env)
        maps.append(task.height_map.heights(sim.particles()))
    return np.stack(maps)


def _plan(task: Task, theta, tool_poses: np.ndarray | None):
    """(plan, controls, the tool's start pose, the simulator's control rows) of ``theta``: the skill's
    own controls, or those that move the tool through ``tool_poses``."""
    plan = task.skill.plan(theta)
    controls = plan.controls()
    if tool_poses is None:
        return plan, controls, plan.start, controls.controls
    return plan, controls, Pose.from_matrix(tool_poses[0]), controls_from_poses(tool_poses)


def _run(task: Task, theta, sim, requires_grad: bool, env: EnvironmentSample | None = None, start=None,
         tool_poses: np.ndarray | None = None):
    plan, controls, pose, rows = _plan(task, theta, tool_poses)
    reset_to(task, sim, env, pose, start)
    state = sim.run(rows, requires_grad=requires_grad)
    return plan, controls, np.asarray(state.x, dtype=np.float64)


def _run_batch(task: Task, items: list, sim, requires_grad: bool, tool_poses: np.ndarray | None = None):
    """[(plan, controls, particles)] of ``items`` — (Θ, environment draw, start soil or None), at most
    the simulator's ``n_envs`` — run together; the simulator holds the environments beyond them. A
    failed rollout raises, naming its item."""
    from celebi.errors import SimulationError

    planned = [_plan(task, theta, tool_poses) for theta, _, _ in items]
    starts = [_draw_start(task, sim, env, p[2], start)
              for (_, env, start), p in zip(items, planned, strict=True)]
    sim.reset(particles=[x for x, _ in starts], tool_pose=[pose for _, pose in starts])
    states = sim.run_batch([p[3] for p in planned], requires_grad=requires_grad)
    for i, error in enumerate(sim.env_errors[: len(items)]):
        if error is not None:
            theta = np.round(planned[i][0].theta, 4).tolist()
            raise SimulationError(f"{task.name}: the rollout of Θ = {theta} failed: {error}")
    return [(plan, controls, np.asarray(state.x, dtype=np.float64))
            for (plan, controls, _, _), state in zip(planned, states, strict=True)]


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
    ``with_vjp`` each map's VJP, which leaves the tape of the last draw — of a batch simulator, of its
    last batch — on the simulator). A batch simulator runs the draws ``n_envs`` at a time."""
    surface = task.height_map
    draws = _draws(envs, starts)
    B = batch_size(sim)
    if B > 1:
        runs = []
        for lo in range(0, len(draws), B):
            items = [(theta, env, start) for env, start in draws[lo : lo + B]]
            runs += _run_batch(task, items, sim, with_vjp, tool_poses)
    else:
        runs = [_run(task, theta, sim, requires_grad=with_vjp, env=env, start=start, tool_poses=tool_poses)
                for env, start in draws]
    maps, vjps = [], []
    for _, _, x in runs:
        if with_vjp:
            h, vjp = surface.heights_and_vjp(x)
            vjps.append(vjp)
        else:
            h = surface.heights(x)
        maps.append(h)
    plan, controls, first = runs[-1][0], runs[-1][1], runs[0][2]
    return plan, controls, first, np.stack(maps), vjps


def rollout(task: Task, theta, sim=None, env: EnvironmentSample | None = None) -> RolloutResult:
    """Simulate ``theta`` on ``task`` (building a simulator unless one is given) and measure it;
    ``env`` perturbs the start (default: the task's nominal start)."""
    return expected_rollout(task, theta, [env], sim=sim)


def rollout_with_grad(task: Task, theta, sim=None, env: EnvironmentSample | None = None) -> RolloutResult:
    """`rollout` plus dL/dΘ through the simulator (step counts held constant)."""
    return expected_rollout(task, theta, [env], sim=sim, with_grad=True)


def _result(task: Task, plan, controls, first, maps, loss, grad_theta, t0, sim, timing) -> RolloutResult:
    heights = maps.mean(axis=0)
    return RolloutResult(
        task=task.name, theta=plan.theta, physical=task.skill.physical(plan.theta),
        waypoints=plan.waypoints(), controls=controls, particles=first, heights=heights,
        features=task.features(heights), loss=loss, wall_time_s=time.perf_counter() - t0,
        grad_theta=grad_theta, samplings=len(maps), timing=timing,
        sample_losses=np.array([task.loss(h)[0] for h in maps]), floor_m=reading_floor(maps, sim.scene),
    )


def expected_rollout(task: Task, theta, envs: Sequence[EnvironmentSample | None] | None = None, sim=None,
                     with_grad: bool = False, *, starts: Sequence[np.ndarray] | None = None,
                     tool_poses: np.ndarray | None = None) -> RolloutResult:
    """``theta`` rolled out from each draw and measured on the mean height map (see the module
    docstring); with ``with_grad`` also d(loss of the mean map)/dΘ.

    The draws: ``envs`` (None: the task's nominal start), and with ``starts`` the start soils they
    perturb (one per draw) instead of the task's. ``tool_poses`` (T, 4, 4): the tool moves through
    these container-frame poses, one per control step, instead of the skill's ideal controls (no
    gradient then: the timing is not a function of Θ the simulator sees).

    The gradient of the mean map's loss needs dL/dh̄ before any draw's reverse pass. A batch
    simulator (``n_envs`` ≥ K) runs the K draws together with the tape, then reverses them together
    (K forward and K reverse passes in one batch each); otherwise, with more than one draw, the
    draws are first run forward, then again with the tape and reversed (2K forward and K reverse).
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
    K, B = len(draws), batch_size(sim)
    one_pass = K == 1 or (B > 1 and K <= B)  # every draw's tape alive when dL/dh̄ is known
    plan, controls, first, maps, vjps = read_draws(task, theta, sim, envs, with_vjp=with_grad and one_pass,
                                                   starts=starts, tool_poses=tool_poses)
    loss, dL_dh = task.loss(maps.mean(axis=0))
    grad_theta = None
    if with_grad:
        grad_theta = np.zeros(task.skill.n_params)
        if one_pass and B > 1:
            for grads in sim.backward_batch([vjp(dL_dh / K) for vjp in vjps]):
                grad_theta += controls.chain(np.asarray(grads.controls, dtype=np.float64))
        elif one_pass:
            grads = sim.backward(vjps[0](dL_dh))
            grad_theta += controls.chain(np.asarray(grads.controls, dtype=np.float64))
        else:  # again, on the tape this time: B draws at a time
            step = max(B, 1)
            for lo in range(0, K, step):
                chunk_starts = None if starts is None else starts[lo : lo + step]
                _, _, _, _, chunk_vjps = read_draws(task, theta, sim, envs[lo : lo + step], with_vjp=True,
                                                    starts=chunk_starts)
                seeds = [vjp(dL_dh / K) for vjp in chunk_vjps]
                for grads in sim.backward_batch(seeds) if B > 1 else [sim.backward(seeds[0])]:
                    grad_theta += controls.chain(np.asarray(grads.controls, dtype=np.float64))
    result = _result(task, plan, controls, first, maps, loss, grad_theta, t0, sim,
                     "ideal" if tool_poses is None else "planned")
    result.untaped_forwards = K if with_grad and not one_pass else 0
    return result


def rollout_many(task: Task, thetas: Sequence, envs: Sequence[EnvironmentSample | None] | None = None,
                 sim=None, with_grad: bool = False, on_result=None, *,
                 starts: Sequence[np.ndarray | None] | None = None) -> list[RolloutResult]:
    """One rollout of each Θ in ``thetas``, each from its own draw (``envs``: one per Θ; None: the
    nominal start for all; ``starts``: one start soil per Θ instead of the task's), with dL/dΘ if
    ``with_grad``: the rollouts of a causal map, a population, central differences. A batch
    simulator (`make_simulator` with ``n_envs``) runs them ``n_envs`` at a time in the same launches;
    otherwise one after another, as `rollout`. ``on_result(i, result)`` is called as each result is
    ready (a progress bar)."""
    thetas = [np.asarray(t, dtype=float) for t in thetas]
    envs = [None] * len(thetas) if envs is None else list(envs)
    starts = [None] * len(thetas) if starts is None else list(starts)
    if not len(envs) == len(starts) == len(thetas):
        raise ConfigError(f"rollout_many: {len(envs)} environment draws and {len(starts)} start soils for "
                          f"{len(thetas)} Θ: give one per Θ")
    sim = sim if sim is not None else make_simulator(task)
    B, out = batch_size(sim), []
    if B == 1:
        for i, (theta, env, start) in enumerate(zip(thetas, envs, starts, strict=True)):
            out.append(expected_rollout(task, theta, [env], sim=sim, with_grad=with_grad,
                                        starts=None if start is None else [start]))
            if on_result is not None:
                on_result(i, out[-1])
        return out
    surface = task.height_map
    for lo in range(0, len(thetas), B):
        t0 = time.perf_counter()
        items = list(zip(thetas[lo : lo + B], envs[lo : lo + B], starts[lo : lo + B], strict=True))
        runs = _run_batch(task, items, sim, with_grad)
        read = [surface.heights_and_vjp(x) if with_grad else (surface.heights(x), None) for _, _, x in runs]
        losses = [task.loss(h) for h, _ in read]
        grads = [None] * len(runs)
        if with_grad:
            seeds = [vjp(dL_dh) for (_, vjp), (_, dL_dh) in zip(read, losses, strict=True)]
            grads = sim.backward_batch(seeds)
        for j, ((plan, controls, x), (h, _), (loss, _), g) in enumerate(
            zip(runs, read, losses, grads, strict=True)
        ):
            grad_theta = None if g is None else controls.chain(np.asarray(g.controls, dtype=np.float64))
            out.append(_result(task, plan, controls, x, h[None], loss, grad_theta, t0, sim, "ideal"))
            if on_result is not None:
                on_result(lo + j, out[-1])
    return out
