"""`Simulator`: run a scene forward and back-propagate through it with bounded memory.

Memory strategy: during a recorded run only the particle state at the start of each simulated
control step is kept (a checkpoint, 25 numbers per particle; with ``checkpoint_every = K`` only
every K-th). `backward` walks the steps in reverse; for each it reloads the checkpoint, replays
the step's substeps into value-only replay slots (each substep's input state, SVD and grid) and
runs the substep adjoints with two gradient-carrying frames. A step with more substeps than
``replay_window`` slots is replayed window by window, from saved window starts. Peak memory is
the checkpoints plus the window, so it grows with the horizon, not with the substep count.
With ``solver.tape_memory_mb`` the last simulated steps of a recorded run that fit in that budget
stay whole on a tape (every substep's replay slots, which the forward records straight onto the
tape; memory for time): their backward replays nothing.
Steps that the tool spends in free air above resting soil are not simulated at all: their
Jacobian is the identity and they need no checkpoint. Soil is settled under gravity before it
is used (``soil.settle_steps``), so that resting soil is an equilibrium, not a sampled lattice.
With ``solver.sleep``, particles that stayed at rest through a simulated step, away from the
tool and from moving soil, sleep (`MPMKernels.update_sleep`): frozen, and scattered once per step;
a step in which every particle sleeps is skipped like a free-air step.

Batches (``n_envs = B``): one simulator holds B environments of the same layout (the scene's grid,
tool and material model, the same particle count), each with its own particles, controls, initial
tool pose, material parameters, Coulomb coefficients and settled soil, and runs them in the same
kernel launches (`run_batch`, `backward_batch`). Every decision above is each environment's own: an
environment in free air, whose particles all sleep, or whose controls have ended, is held — frozen
whole for the step, as if the step had not happened to it — while the others are simulated; a step
that no environment simulates is skipped. Each environment's result is the one it gets alone (in
float64 on one thread, bit for bit): only the launches are shared. B = 1 is the simulator as it was.
`reset`, `run_batch` and `backward_batch` take per-environment lists of up to B items: environment e
gets item e, and the environments beyond the list are held (a partial batch needs no padding).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import taichi as ti
from scipy.spatial.transform import Rotation
from tqdm.auto import tqdm

from celebi.errors import ConfigError, SimulationError
from celebi.geometry import Pose
from celebi.sim import kernel_pool
from celebi.sim.config import SceneConfig, load_scene, with_overrides
from celebi.sim.kernels import ENV_AWAKE, ENV_HELD, ENV_SLEEP, STATE_WIDTH, MPMKernels, ReplaySlots
from celebi.sim.kinematics import pose_vjp, substep_poses
from celebi.sim.materials import Material
from celebi.sim.runtime import Arch, Precision, current_runtime, ensure_runtime
from celebi.sim.sampling import sample_box

logger = logging.getLogger(__name__)

CHECKPOINT_CHUNK = 16  # steps per checkpoint allocation: memory follows the steps actually simulated


@dataclass(frozen=True)
class SimState:
    """Particle positions ``x`` and velocities ``v`` (N×3, m and m/s, container frame) and the tool pose."""

    x: np.ndarray
    v: np.ndarray
    tool_pose: Pose


@dataclass(frozen=True)
class SimGradients:
    """Gradients of a loss of the final state with respect to the inputs of the last recorded run.

    ``controls`` (T×6, per control row), ``initial_pose`` (6: position then rotation vector),
    ``material`` (per unit of each parameter of the scene's material, e.g. per degree of friction
    angle; the keys are `Material.parameter_names`),
    ``initial_x`` / ``initial_v`` (N×3, the particle state at the start of the run),
    ``friction`` (per unit of each Coulomb coefficient, keys `FRICTIONS`: ``"tool"`` soil–tool,
    ``"wall"`` soil–wall and lid, ``"floor"`` soil–floor; zero where the container's law is not
    ``"friction"``).
    """

    controls: np.ndarray
    initial_pose: np.ndarray
    material: dict[str, float]
    initial_x: np.ndarray
    initial_v: np.ndarray
    friction: dict[str, float] = field(default_factory=dict)


#: the Coulomb coefficients a simulator takes at run time (`Simulator.set_friction`), in this order
FRICTIONS = ("tool", "wall", "floor")


@dataclass
class RunStats:
    """What the last `run` did: steps simulated and skipped (free air or all asleep, with their
    indices), particle-steps simulated (awake particles summed over simulated steps), states
    checkpointed, steps kept whole on the tape, wall time, bytes allocated for checkpoints. In a
    batch, `Simulator.stats` counts the batch's steps (a step is simulated when any environment is)
    and `Simulator.env_stats` each environment's own."""

    steps: int = 0
    simulated_steps: int = 0
    awake_particle_steps: int = 0
    skipped_at: list[int] = field(default_factory=list)
    checkpoints: int = 0
    taped_steps: int = 0
    wall_s: float = 0.0
    checkpoint_bytes: int = 0

    @property
    def skipped_steps(self) -> int:
        return len(self.skipped_at)


@dataclass
class _Tape:
    controls: list[np.ndarray]  # per environment (T_e, 6)
    position0: np.ndarray  # (B, 3)
    rotvec0: np.ndarray  # (B, 3)
    R: np.ndarray  # (B, T·n + 1, 3, 3): every environment's poses, held at its last after its controls end
    P: np.ndarray  # (B, T·n + 1, 3)
    skipped: list[bool] = field(default_factory=list)
    asleep: dict[int, np.ndarray] = field(default_factory=dict)  # step → which particles were frozen
    capacity: int = 0  # how many steps the tape entries hold (`Simulator._tape_entries`)
    kept: dict[int, int] = field(default_factory=dict)  # step → its tape entry, for the steps kept whole
    n_kept: int = 0
    chunks: list = field(default_factory=list)
    n_saved: int = 0
    final: object = None  # the state at the end of the run, restored after each backward

    def keep(self, step: int) -> int:
        """The tape entry for simulated step ``step``: a ring, so that the run's last ``capacity``
        simulated steps end up on it (an older step loses its entry and is replayed instead)."""
        entry = self.n_kept % self.capacity
        self.kept = {s: e for s, e in self.kept.items() if e != entry}
        self.kept[step] = entry
        self.n_kept += 1
        return entry


def _is_single(value, ndim: int) -> bool:
    """Whether ``value`` is one value for every environment (None, a `Pose`, an array of ``ndim``
    dimensions) rather than a sequence of one per environment."""
    if value is None or isinstance(value, (np.ndarray, Pose)):
        return value is None or isinstance(value, Pose) or value.ndim == ndim
    try:
        return np.asarray(value, dtype=float).ndim == ndim
    except (TypeError, ValueError):
        return False


class Simulator:
    """MLS-MPM sand in a container, moved by a kinematic shovel; with ``n_envs`` > 1, a batch of such.

    Example::

        sim = Simulator(load_scene(), precision="f64")
        sim.run(controls, requires_grad=True)        # controls: (T, 6), see celebi.sim.kinematics
        grads = sim.backward(grad_x=dloss_dx)        # dloss_dx: (N, 3) for a loss of the final positions

        batch = Simulator(load_scene(), n_envs=4)
        batch.reset(particles=[x0, x1, x2, x3])      # each environment its own soil (and tool pose)
        batch.set_material({"friction_angle_deg": 34.0}, env=2)
        states = batch.run_batch([c0, c1, c2, c3], requires_grad=True)   # lengths may differ
        grads = batch.backward_batch([g0, g1, g2, g3])

        batch.reset(particles=[x0, x1])              # a partial batch: environments 2 and 3 are held
        states = batch.run_batch([c0, c1])           # two states
    """

    def __init__(
        self,
        scene: SceneConfig | None = None,
        *,
        particles: np.ndarray | None = None,
        particle_volume: float | None = None,
        arch: Arch = "auto",
        precision: Precision = "f32",
        deterministic: bool = False,
        progress: bool = False,
        n_envs: int = 1,
    ):
        scene = scene if scene is not None else load_scene()
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ConfigError(f"n_envs must be an integer >= 1 (environments in the batch), got {n_envs!r}")
        self.n_envs = int(n_envs)
        self._scenes = [scene] * self.n_envs  # each environment's scene: its material and frictions
        self.runtime = ensure_runtime(arch, precision, deterministic)
        self._np_dtype = np.float64 if precision == "f64" else np.float32
        self._initial_particles, self._particle_volume = self._initial_state(particles, particle_volume)
        self.n_particles = len(self._initial_particles)  # per environment
        # kernels of a closed simulator of the same layout, if one waits (no compiling: `kernel_pool`)
        self._pool_key, self.k = kernel_pool.acquire(scene, self.n_particles, self.runtime.dtype, self.n_envs)
        NP = self.k.NP
        self._segment_store = ti.ndarray(
            self.runtime.dtype, shape=(scene.solver.checkpoint_every, NP, STATE_WIDTH)
        )
        self._window_starts = ti.ndarray(self.runtime.dtype, shape=(self._n_windows, NP, STATE_WIDTH))
        self._rest = ti.ndarray(self.runtime.dtype, shape=(1, NP, STATE_WIDTH))
        B = self.n_envs
        self._rest_sources: list[np.ndarray | None] = [None] * B  # the particles each rest was settled from
        self._rest_equilibrium = [False] * B  # whether each environment's rest was seen to stay at rest
        self._at_rest = [False] * B  # whether each current soil is known to be an equilibrium (see `run`)
        self._positions = np.zeros((B, 3))
        self._rotations = np.tile(np.eye(3), (B, 1, 1))
        self.stats = RunStats()
        self.env_stats = [self.stats] * B
        self.env_errors: list[str | None] = [None] * B  # why an environment of the last run failed
        self._failed_states: dict[int, SimState] = {}  # its state when it failed
        self._tape: _Tape | None = None
        self._tape_entries: list[ReplaySlots] = []  # one step's substeps each
        self._window: ReplaySlots | None = None  # the replay window, from the first replay on
        self._closed = False
        self.set_material(scene.material)
        for e in range(B):
            self._write_friction(e)
        self.reset(progress=progress)

    # ------------------------------------------------------------------ set-up

    @property
    def scene(self) -> SceneConfig:
        """The scene of environment 0 (every environment's layout; `env_scene` for the others)."""
        return self._scenes[0]

    def env_scene(self, env: int) -> SceneConfig:
        """Environment ``env``'s scene: its material and Coulomb coefficients."""
        return self._scenes[self._env(env)]

    @property
    def _n_windows(self) -> int:
        return -(-self.k.n_sub // self.k.window)

    def _env(self, env: int) -> int:
        if isinstance(env, bool) or not isinstance(env, (int, np.integer)) or not 0 <= env < self.n_envs:
            raise ConfigError(f"env must be an environment index in [0, {self.n_envs - 1}], got {env!r}")
        return int(env)

    def _envs(self, env: int | None) -> list[int]:
        return list(range(self.n_envs)) if env is None else [self._env(env)]

    def _per_env(self, name: str, value, ndim: int) -> list:
        """``value`` per environment: one value (None, a `Pose`, or an array of ``ndim`` dimensions)
        for all of them (a list of ``n_envs``), or a sequence of one per environment for the first
        1 … ``n_envs`` of them (the caller holds the others)."""
        if _is_single(value, ndim):
            return [value] * self.n_envs
        return list(self._sequence(name, value, "one value for every environment or "))

    def _sequence(self, name: str, value, alternative: str = "") -> Sequence:
        """``value`` if it is a sequence of 1 … ``n_envs`` items (one per environment, from
        environment 0), else a `ConfigError` naming ``name`` and the lengths allowed."""
        if not isinstance(value, Sequence) or not 1 <= len(value) <= self.n_envs:
            allowed = "1" if self.n_envs == 1 else f"1 to {self.n_envs}"
            raise ConfigError(
                f"{name} must be {alternative}a sequence of {allowed} (one per environment, the ones "
                f"beyond it held; n_envs = {self.n_envs}), got {type(value).__name__}"
                + (f" of length {len(value)}" if isinstance(value, Sequence) else "")
            )
        return value

    def _initial_state(self, particles, particle_volume) -> tuple[np.ndarray, float]:
        if particles is None:
            soil = self.scene.soil
            return sample_box(soil.box_min, soil.box_max, self.scene.lattice_spacing, soil.jitter, soil.seed)
        x = self._check_particles(particles)
        vol = self.scene.particle_volume if particle_volume is None else float(particle_volume)
        if not (math.isfinite(vol) and vol > 0):
            raise ConfigError(f"particle_volume must be > 0 m³, got {particle_volume}")
        return x, vol

    def _check_particles(self, particles) -> np.ndarray:
        x = np.asarray(particles, dtype=float)
        if x.ndim != 2 or x.shape[1] != 3 or len(x) == 0:
            raise ConfigError(f"particles must have shape (N, 3) with N >= 1, got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ConfigError("particles must be finite")
        size = np.array(self.scene.container.size)
        if np.any(x < 0) or np.any(x > size):
            raise ConfigError(f"particles must lie inside the container [0, {list(size)}] m")
        return x

    def _live(self) -> MPMKernels:
        if self._closed:
            raise SimulationError("this simulator was closed")
        live = current_runtime()
        if live is None or live.generation != self.runtime.generation:
            raise SimulationError(
                "the Taichi runtime was re-initialised (another simulator asked for a different "
                "arch/precision); "
                "create this simulator again"
            )
        return self.k

    def set_material(self, material: Material | dict, env: int | None = None) -> None:
        """Change material parameters (validated with the rest of the scene, incl. time-step stability):
        a dict of fields to change, or a whole material of the same model; of environment ``env``, or
        of every environment (None).

        The model itself is compiled into the kernels: another model needs a new Simulator. The current
        soil state is kept; the next `reset` settles the soil again under the new material.
        """
        k, model = self._live(), self.scene.material.model
        envs = self._envs(env)
        values = material.model_dump() if isinstance(material, Material) else dict(material)
        if values.get("model", model) != model:
            raise ConfigError(
                f"this simulator is compiled for material model {model!r}; build a new Simulator for "
                f"{values['model']!r}"
            )
        scenes = {e: with_overrides(self._scenes[e], material=values) for e in envs}  # all valid first
        for e, scene in scenes.items():
            self._scenes[e] = scene
            for i, (value, _) in enumerate(scene.material.kernel_values()):
                k.params[e, i] = value
            self._rest_sources[e] = None
        k.copy_params_to_particles()
        k.p_vol[None] = self._particle_volume
        self._tape = None

    @property
    def friction(self) -> dict[str, float]:
        """The Coulomb coefficients in use (environment 0's; `friction_of` for the others), keyed by
        `FRICTIONS`."""
        return self.friction_of(0)

    def friction_of(self, env: int) -> dict[str, float]:
        scene = self._scenes[self._env(env)]
        c = scene.container
        return {"tool": scene.tool.friction, "wall": c.friction, "floor": c.floor_coefficient}

    def set_friction(self, tool: float | None = None, wall: float | None = None,
                     floor: float | None = None, env: int | None = None) -> None:
        """Change Coulomb coefficients (None: keep): soil–``tool``, soil–``wall`` (and the lid) and
        soil–``floor``, of environment ``env`` or of every environment (None). Run-time parameters (no
        compiling), with gradients in `SimGradients.friction`.

        Each coefficient is its own parameter: ``wall`` leaves the floor as it is, even where the
        scene's floor followed the walls. As with `set_material`, the next `reset` settles the soil
        again (the walls and the floor hold it as it settles)."""
        self._live()
        envs = self._envs(env)
        values = {"tool": tool, "wall": wall, "floor": floor}
        for name, value in values.items():
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"set_friction: {name} must be a finite Coulomb coefficient >= 0, "
                                  f"got {value}")
        for e in envs:
            scene = self._scenes[e]
            container = {}
            if wall is not None:
                container["friction"] = float(wall)
                if floor is None and scene.container.floor_friction is None:
                    container["floor_friction"] = scene.container.floor_coefficient  # the floor stays
            if floor is not None:
                container["floor_friction"] = float(floor)
            sections = {"container": container} if container else {}
            if tool is not None:
                sections["tool"] = {"friction": float(tool)}
            if sections:
                self._scenes[e] = with_overrides(scene, **sections)
                self._write_friction(e)
                self._rest_sources[e] = None
                self._tape = None

    def _write_friction(self, env: int) -> None:
        k, mu, i = self.k, self.friction_of(env), self.k.env_key(env)
        k.tool_mu[i], k.wall_mu[i], k.floor_mu[i] = mu["tool"], mu["wall"], mu["floor"]

    def reset(
        self,
        particles: np.ndarray | Sequence[np.ndarray] | None = None,
        tool_pose: Pose | Sequence[Pose] | None = None,
        progress: bool = False,
    ) -> None:
        """Settled soil from ``particles`` (default: the initial particles), the tool at ``tool_pose``
        (default: the scene's); in a batch, one of each for every environment, or a sequence of one
        per environment for environments 0 … K−1 (K ≤ ``n_envs``; a sequence of one and a single value
        of the other: the value for each of the K; two sequences: of the same length).

        Environments beyond K are held: back at the soil they were last settled to (restored, not
        settled again — settled under the material and friction they had then), their tool where it
        was; `run_batch` with K controls then holds them through the run. A sequence longer than
        ``n_envs`` is a `ConfigError`.

        The soil is settled once (``soil.settle_steps``, with a progress bar if ``progress``; the
        environments that need it together, the others held) and kept: resetting to the same
        particles under the same material restores that rest state without simulating again.
        """
        k = self._live()
        xs = self._per_env("particles", particles, 2)
        poses = self._per_env("tool_pose", tool_pose, 0)
        K = min(len(xs), len(poses))
        if not (_is_single(particles, 2) or _is_single(tool_pose, 0)) and len(xs) != len(poses):
            raise ConfigError(f"reset: particles for {len(xs)} environments but tool_pose for {len(poses)}: "
                              "give both for the same environments (or one value of either for all)")
        xs = [self._initial_particles if x is None else self._check_particles(x) for x in xs[:K]]
        for x in xs:
            if len(x) != self.n_particles:
                raise ConfigError(
                    f"particles has {len(x)} rows but this simulator was built for {self.n_particles}; "
                    "build a new Simulator for a different particle count"
                )
        pending = [
            e for e, x in enumerate(xs)
            if self._rest_sources[e] is None or not np.array_equal(x, self._rest_sources[e])
        ]
        if pending:
            self._settle(xs, pending, progress)
        k.load_checkpoint(0, self._rest, 0)  # every environment's rest state, the held ones' too
        self._failed_states, self.env_errors = {}, [None] * self.n_envs
        self._at_rest = list(self._rest_equilibrium)
        self._wake_all(calm=self._at_rest)
        for e, pose in enumerate(poses[:K]):
            pose = pose if pose is not None else Pose(self.scene.tool.position, self.scene.tool.rotvec)
            self._positions[e] = np.array(pose.position, dtype=float)
            self._rotations[e] = pose.rotation
        self._tape = None

    def _settle(self, xs: list[np.ndarray], pending: list[int], progress: bool) -> None:
        """Unstressed particles at ``xs[e]`` for each environment in ``pending``, simulated alone for
        ``soil.settle_steps`` steps and then stopped (v = C = 0), become the rest states that `reset`
        restores; the other environments are held at their rest states meanwhile."""
        k, steps, N, B = self.k, self.scene.soil.settle_steps, self.n_particles, self.n_envs
        self._wake_all(calm=[False] * B)
        f = self._np_dtype
        x = np.zeros((2, B * N, 3), dtype=f)
        v = np.zeros((2, B * N, 3), dtype=f)
        C = np.zeros((2, B * N, 3, 3), dtype=f)
        F = np.broadcast_to(np.eye(3, dtype=f), (2, B * N, 3, 3)).copy()
        Jp = np.zeros((2, B * N), dtype=f)
        if len(pending) < B:  # the others start (and stay) at their rest states
            rest = self._rest.to_numpy()[0]
            x[0], v[0], Jp[0] = rest[:, :3], rest[:, 3:6], rest[:, 24]
            C[0], F[0] = rest[:, 6:15].reshape(-1, 3, 3), rest[:, 15:24].reshape(-1, 3, 3)
        for e in pending:
            sl = slice(e * N, (e + 1) * N)
            x[0, sl], v[0, sl], C[0, sl], F[0, sl], Jp[0, sl] = xs[e], 0.0, 0.0, np.eye(3), 0.0
        k.x.from_numpy(x)
        k.v.from_numpy(v)
        k.C.from_numpy(C)
        k.F.from_numpy(F)
        k.Jp.from_numpy(Jp)
        speeds = np.full(B, math.inf)
        if steps:
            self._set_tool_poses(*self._parked_poses())
            if B > 1:
                self._set_env_modes([ENV_AWAKE if e in pending else ENV_HELD for e in range(B)])
            for _ in tqdm(range(steps), desc="settling soil", unit="step", disable=not progress, leave=False):
                self._advance_step()
            speeds, _ = self._probe(f"while the soil settled ({steps} steps)")
            k.v.fill(0.0)  # (the held environments' rest states are at v = C = 0 already)
            k.C.fill(0.0)
            logger.debug("soil settled in %d steps; fastest particle %.2g m/s before stopping",
                         steps, float(speeds[pending].max()))
        k.save_checkpoint(0, self._rest, 0)
        for e in pending:
            self._rest_sources[e] = xs[e].copy()
            # Settled soil that had come to rest is an equilibrium; sampled soil (F = I) is not, however
            # still: under gravity it moves on its first step.
            self._rest_equilibrium[e] = steps > 0 and speeds[e] < self.scene.solver.rest_speed

    def _wake_all(self, calm: list[bool]) -> None:
        """Every particle awake; soil known to be an equilibrium counts as calm at this step boundary
        (it sleeps after its first simulated step away from the tool and from moving soil)."""
        self.k.asleep.fill(0)
        if all(calm) or not any(calm):
            self.k.calm.fill(1 if calm[0] else 0)
        else:
            self.k.calm.from_numpy(np.repeat(np.array(calm, dtype=np.int32), self.n_particles))
        self.k.sleep_mv.fill(0.0)
        self.k.sleep_m.fill(0.0)

    def _set_env_modes(self, modes: list[int], reach: np.ndarray | None = None) -> None:
        """What `MPMKernels.update_sleep` does per environment (ENV_SLEEP with the environment's reach
        in m, ENV_AWAKE, ENV_HELD), applied now."""
        k = self.k
        k.env_mode.from_numpy(np.array(modes, dtype=np.int32))
        if reach is not None:
            k.sleep_reach.from_numpy(np.asarray(reach, dtype=self._np_dtype))
        k.update_sleep(self.scene.solver.rest_speed)

    def _parked_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Tool poses of one step with the tool held above the container, out of every node's reach."""
        size, dx = np.array(self.scene.container.size), self.scene.grid.dx
        clearance = self.k.geometry.bounding_radius + (self.scene.solver.free_air_margin_cells + 2) * dx
        park = np.array([size[0] / 2, size[1] / 2, size[2] + clearance])
        n, B = self.k.n_sub, self.n_envs
        return np.tile(park, (B, n + 1, 1)), np.tile(np.eye(3), (B, n + 1, 1, 1))

    # ------------------------------------------------------------------ state

    @property
    def initial_particles(self) -> np.ndarray:
        """The particles (m, container frame) that `reset` settles by default (a copy)."""
        return self._initial_particles.copy()

    @property
    def tool_pose(self) -> Pose:
        """Environment 0's tool pose (`states` for every environment's)."""
        return self._tool_pose(0)

    def _tool_pose(self, env: int) -> Pose:
        rotvec = Rotation.from_matrix(self._rotations[env]).as_rotvec()
        return Pose(tuple(self._positions[env]), tuple(rotvec))

    def particles(self, env: int = 0) -> np.ndarray:
        """Current particle positions of environment ``env`` (N×3, metres, container frame)."""
        e, N = self._env(env), self.n_particles
        return self._live().x.to_numpy()[0, e * N : (e + 1) * N].astype(float)

    def state(self, env: int = 0) -> SimState:
        return self.states()[self._env(env)]

    def states(self) -> list[SimState]:
        """Every environment's current state."""
        k, N = self._live(), self.n_particles
        x, v = k.x.to_numpy()[0].astype(float), k.v.to_numpy()[0].astype(float)
        return [
            self._failed_states.get(e)
            or SimState(x=x[e * N : (e + 1) * N], v=v[e * N : (e + 1) * N], tool_pose=self._tool_pose(e))
            for e in range(self.n_envs)
        ]

    # ------------------------------------------------------------------ forward

    def _set_tool_poses(self, P: np.ndarray, R: np.ndarray) -> None:
        """Every environment's tool poses at the step's substep boundaries: (B, n+1, 3) and (B, n+1, 3, 3)."""
        self.k.tool_p.from_numpy(P.astype(self._np_dtype))
        self.k.tool_R.from_numpy(R.astype(self._np_dtype))

    def _probe(self, when: str, failed: list[str | None] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per environment, the fastest particle's speed (m/s) and the particles' smallest distance to
        the tool (m, tool pose 0 of the step). Divergence raises; in a batch given ``failed`` (one entry
        per environment), it is written there instead for each environment that diverged, and the
        batch goes on without them (it raises when none is left)."""
        k, limit = self.k, self.scene.solver.max_speed
        k.probe(0)
        speeds = np.sqrt(np.maximum(k.max_speed2.to_numpy().astype(float), 0.0))
        for e in np.flatnonzero(~np.isfinite(speeds) | (speeds > limit)):
            if failed is not None and failed[e] is not None:
                continue  # held since it failed
            where = f" in environment {e}" if self.n_envs > 1 else ""
            message = (
                f"simulation diverged {when}{where}: particle speed {speeds[e]} m/s exceeds "
                f"solver.max_speed = {limit} m/s (time step too large for the material?)"
            )
            if failed is None or self.n_envs == 1:
                raise SimulationError(message)
            failed[e] = message
            self._quarantine(e)
            logger.warning("%s; the batch goes on without it", message)
        if failed is not None and all(f is not None for f in failed):
            raise SimulationError("every environment of the batch failed: " + "; ".join(failed))
        return speeds, np.atleast_1d(k.min_dist.to_numpy()).astype(float)

    def _quarantine(self, env: int) -> None:
        """Keep a failed environment's state (what `states` reports for it) and put its rest state in
        its place: a diverged soil held in the batch could reach outside its grid (a non-finite
        position has no node), while its rest state stays put harmlessly."""
        k, N = self.k, self.n_particles
        sl = slice(env * N, (env + 1) * N)
        x, v = k.x.to_numpy(), k.v.to_numpy()
        self._failed_states[env] = SimState(
            x=x[0, sl].astype(float), v=v[0, sl].astype(float), tool_pose=self._tool_pose(env)
        )
        rest = self._rest.to_numpy()[0, sl]
        C, F, Jp = k.C.to_numpy(), k.F.to_numpy(), k.Jp.to_numpy()
        x[0, sl], v[0, sl], Jp[0, sl] = rest[:, :3], rest[:, 3:6], rest[:, 24]
        C[0, sl], F[0, sl] = rest[:, 6:15].reshape(-1, 3, 3), rest[:, 15:24].reshape(-1, 3, 3)
        for fld, value in ((k.x, x), (k.v, v), (k.C, C), (k.F, F), (k.Jp, Jp)):
            fld.from_numpy(value)

    def _save_checkpoint(self, tape: _Tape) -> None:
        """Store the state at the start of a simulated step (every ``checkpoint_every``-th of them)."""
        chunk, slot = divmod(tape.n_saved, CHECKPOINT_CHUNK)
        if chunk == len(tape.chunks):
            tape.chunks.append(
                ti.ndarray(self.runtime.dtype, shape=(CHECKPOINT_CHUNK, self.k.NP, STATE_WIDTH))
            )
        self.k.save_checkpoint(0, tape.chunks[chunk], slot)
        tape.n_saved += 1

    @property
    def tape_step_bytes(self) -> int:
        """Bytes one step takes on the tape (`SolverConfig.tape_memory_mb`)."""
        return self.k.slot_bytes(self.k.n_sub)

    def _tape_entry(self, entry: int) -> ReplaySlots:
        """Tape entry ``entry`` (one step's substeps), allocated on first use and kept for later runs
        until `close`."""
        while len(self._tape_entries) <= entry:
            self._tape_entries.append(self.k.new_slots(self.k.n_sub))
        return self._tape_entries[entry]

    def _advance_step(self, entry: int | None = None) -> None:
        """The substeps of one step (after the frozen particles' share of the grid); with a tape
        ``entry`` each is recorded onto its row of the entry."""
        k, n = self.k, self.k.n_sub
        if k.sleep:
            k.refresh_sleep()
        slots = None if entry is None else self._tape_entry(entry)
        for s in range(n):
            k.substep(s % 2, s, slots, s)
        if n % 2:
            k.copy_frame(1, 0)

    def _check_controls(self, controls) -> list[np.ndarray]:
        """One (T_e, 6) array per environment given (one array: the same for all)."""
        batch = self._per_env("controls", controls, 2)
        out = []
        for e, c in enumerate(batch):
            c = np.asarray(c, dtype=float)
            if c.ndim != 2 or c.shape[1] != 6:
                where = f" (environment {e})" if self.n_envs > 1 else ""
                raise ConfigError(f"controls must have shape (T, 6){where}, got {c.shape}")
            out.append(c)
        return out

    def run(self, controls: np.ndarray, requires_grad: bool = False, progress: bool = False) -> SimState:
        """Advance one control step per row of ``controls`` (T×6) from the current state.

        With ``requires_grad`` the run is recorded for one following `backward`; its last simulated
        steps stay whole on the tape, as many as ``solver.tape_memory_mb`` holds, so that the backward
        need not replay them. A batch runs with `run_batch`.
        """
        self._single("run", "run_batch")
        return self.run_batch([controls], requires_grad, progress)[0]

    def _single(self, name: str, batched: str) -> None:
        if self.n_envs != 1:
            raise ConfigError(f"{name}() is for a simulator of one environment; this one holds "
                              f"{self.n_envs}: use {batched}()")

    def run_batch(
        self, controls: np.ndarray | Sequence[np.ndarray], requires_grad: bool = False, progress: bool = False
    ) -> list[SimState]:
        """`run` for every environment at once: ``controls`` is one (T, 6) array for all of them or one
        (T_e, 6) array per environment for environments 0 … K−1 (K ≤ ``n_envs``; lengths may differ:
        an environment whose controls have ended is held until the longest ends; T_e = 0 holds it
        throughout, and so are the environments beyond K: no controls, their state unchanged, no
        gradient). Returns the state of each environment given controls (all of them for one array),
        in order; `states` gives every environment's. A sequence longer than ``n_envs`` is a
        `ConfigError`.

        An environment whose rollout fails (diverges, or ends with non-finite positions) is held from
        then on and reported in `env_errors` (its message; None for the others), which finish; its
        state is where it stopped and `backward_batch` gives it no gradient. The batch raises only
        when every environment failed (a single environment raises as it always did)."""
        k = self._live()
        controls = self._check_controls(controls)
        given = len(controls)
        n, B, N = k.n_sub, self.n_envs, self.n_particles
        controls += [np.zeros((0, 6))] * (B - given)  # the environments beyond the list: held
        T = max(len(c) for c in controls)
        rotvec0 = np.array([Rotation.from_matrix(R).as_rotvec() for R in self._rotations])
        P = np.empty((B, T * n + 1, 3))
        R = np.empty((B, T * n + 1, 3, 3))
        for e, c in enumerate(controls):
            P_e, R_e = substep_poses(self._positions[e], rotvec0[e], c, n)
            P[e, : len(P_e)], R[e, : len(R_e)] = P_e, R_e
            P[e, len(P_e) :], R[e, len(R_e) :] = P_e[-1], R_e[-1]
        tape = None
        if requires_grad:
            # the budget is per environment: a batch keeps as many steps whole as one environment would
            capacity = int(self.scene.solver.tape_memory_mb * 2**20 * B // self.tape_step_bytes)
            tape = _Tape(
                [c.copy() for c in controls], self._positions.copy(), rotvec0, R, P, capacity=capacity
            )
        self._tape = None
        self._failed_states = {}
        stats = RunStats(steps=T)
        env_stats = [RunStats(steps=len(c)) for c in controls] if B > 1 else [stats]
        solver, dx = self.scene.solver, self.scene.grid.dx
        t0 = time.perf_counter()
        # Free air: a step is skipped only while the tool is out of reach and the soil is known to be
        # an equilibrium — settled soil, or soil that stayed slow through a whole simulated free-air
        # step. Slow alone is not enough: sampled or reconstructed soil starts at v = 0 and falls.
        on_trial = [False] * B  # the last step was simulated in free air, starting slow
        failed: list[str | None] = [None] * B
        for step in tqdm(range(T), desc="simulating", unit="step", disable=not progress, leave=False):
            self._set_tool_poses(P[:, step * n : step * n + n + 1], R[:, step * n : step * n + n + 1])
            speeds, min_dist = self._probe(f"before step {step}", failed)
            simulate = np.zeros(B, dtype=bool)
            reach = np.zeros(B)
            for e, c in enumerate(controls):
                if step >= len(c) or failed[e] is not None:
                    continue  # its controls have ended, or it failed: held
                turn = np.linalg.norm(c[step, 3:]) * k.geometry.bounding_radius
                sweep = float(np.linalg.norm(c[step, :3]) + turn)
                reach[e] = solver.free_air_margin_cells * dx + sweep
                far, slow = min_dist[e] > reach[e], speeds[e] < solver.rest_speed
                self._at_rest[e] = far and slow and (self._at_rest[e] or on_trial[e])
                skipped = solver.free_air_skip and self._at_rest[e]
                on_trial[e] = far and slow and not skipped
                simulate[e] = not skipped
            awake = np.where(simulate, N, 0)
            if k.sleep and simulate.any():
                simulated_mode = ENV_SLEEP if solver.sleep else ENV_AWAKE
                modes = [simulated_mode if s else ENV_HELD for s in simulate]
                self._set_env_modes(modes, reach + solver.sleep_margin_cells * dx)
                awake = np.where(simulate, k.n_awake.to_numpy(), 0)
                simulate &= awake > 0  # every particle sleeps: nothing moves but the tool
                if tape is not None and simulate.any() and awake.sum() < B * N:
                    tape.asleep[step] = k.asleep.to_numpy().astype(bool)
            if simulate.any():
                if tape is not None and stats.simulated_steps % solver.checkpoint_every == 0:
                    self._save_checkpoint(tape)
                stats.simulated_steps += 1
                stats.awake_particle_steps += int(awake[simulate].sum())
                if B > 1:
                    for e in np.flatnonzero(simulate):
                        env_stats[e].simulated_steps += 1
                        env_stats[e].awake_particle_steps += int(awake[e])
                self._advance_step(tape.keep(step) if tape is not None and tape.capacity else None)
            if tape is not None:
                tape.skipped.append(not simulate.any())
            if not simulate.any():
                stats.skipped_at.append(step)
            if B > 1:
                for e in np.flatnonzero(~simulate):
                    if step < len(controls[e]):
                        env_stats[e].skipped_at.append(step)
        ti.sync()
        stats.wall_s = time.perf_counter() - t0
        if tape is not None:
            stats.checkpoints = tape.n_saved
            stats.taped_steps = len(tape.kept)
            tape.final = ti.ndarray(self.runtime.dtype, shape=(1, k.NP, STATE_WIDTH))
            k.save_checkpoint(0, tape.final, 0)
            stats.checkpoint_bytes = (
                (len(tape.chunks) * CHECKPOINT_CHUNK + 1)
                * k.NP
                * STATE_WIDTH
                * np.dtype(self._np_dtype).itemsize
            )
        for s in env_stats:
            if s is not stats:
                s.wall_s, s.checkpoints, s.taped_steps = stats.wall_s, stats.checkpoints, stats.taped_steps
                s.checkpoint_bytes = stats.checkpoint_bytes // B
        self.stats, self.env_stats = stats, env_stats
        self._positions, self._rotations = P[:, -1].copy(), R[:, -1].copy()
        self._tape = tape
        states = self.states()
        for e, state in enumerate(states):
            if failed[e] is None and not np.all(np.isfinite(state.x)):
                failed[e] = "simulation produced non-finite particle positions" + (
                    f" in environment {e}" if B > 1 else ""
                )
                if B == 1:
                    raise SimulationError(failed[e])
                self._quarantine(e)  # as a divergence caught by the probe: its rest state in its place
        self.env_errors = failed
        if all(f is not None for f in failed):
            raise SimulationError("every environment of the batch failed: " + "; ".join(failed))
        return states[:given]

    # ------------------------------------------------------------------ backward

    def backward(
        self, grad_x: np.ndarray, grad_v: np.ndarray | None = None, progress: bool = False
    ) -> SimGradients:
        """Gradients of a loss L(x_T, v_T) of the final state, given dL/dx_T (and optionally dL/dv_T).
        A batch back-propagates with `backward_batch`."""
        self._single("backward", "backward_batch")
        return self.backward_batch([grad_x], None if grad_v is None else [grad_v], progress)[0]

    def backward_batch(
        self,
        grad_x: Sequence[np.ndarray],
        grad_v: Sequence[np.ndarray | None] | None = None,
        progress: bool = False,
    ) -> list[SimGradients | None]:
        """`backward` for the environments of the last `run_batch`: one dL/dx_T (N×3) per environment
        for environments 0 … K−1 (K ≤ ``n_envs``; None: no loss of its final positions), optionally
        dL/dv_T for at most as many; one `SimGradients` per environment given, None for one that failed
        (`env_errors`). The environments beyond K get no gradient (their seed is zero and nothing of
        theirs is returned). A sequence longer than ``n_envs`` is a `ConfigError`."""
        k = self._live()
        tape = self._tape
        if tape is None:
            raise SimulationError("backward() needs a preceding run(..., requires_grad=True) on this state")
        B, N = self.n_envs, self.n_particles
        given = len(self._sequence("grad_x", grad_x))
        grad_v = [None] * given if grad_v is None else grad_v
        if len(self._sequence("grad_v", grad_v)) > given:
            raise ConfigError(f"grad_v has {len(grad_v)} arrays but grad_x {given}: give dL/dv_T for at "
                              "most the environments given dL/dx_T")
        seeds = {"grad_x": np.zeros((2, B * N, 3), dtype=self._np_dtype), "grad_v": None}
        seeds["grad_v"] = np.zeros_like(seeds["grad_x"])
        for name, per_env in (("grad_x", grad_x), ("grad_v", grad_v)):
            for e, g in enumerate(per_env):
                if self.env_errors[e] is not None:
                    continue  # held since it failed: no gradient flows through it
                g = np.zeros((N, 3)) if g is None else np.asarray(g, dtype=float)
                if g.shape != (N, 3) or not np.all(np.isfinite(g)):
                    where = f" (environment {e})" if B > 1 else ""
                    raise ConfigError(
                        f"{name} must be a finite array of shape ({N}, 3){where}, got {g.shape}"
                    )
                seeds[name][0, e * N : (e + 1) * N] = g
        # Seed the adjoint of the final state in frame 0's gradients (replays overwrite values only).
        for fld in (k.x, k.v, k.C, k.F, k.Jp, k.particle_params, k.tool_p, k.tool_R, *self._mu_fields):
            fld.grad.fill(0.0)
        k.x.grad.from_numpy(seeds["grad_x"])
        k.v.grad.from_numpy(seeds["grad_v"])

        n, T = k.n_sub, tape.P.shape[1] // k.n_sub
        grad_P = np.zeros((B, T * n + 1, 3))
        grad_R = np.zeros((B, T * n + 1, 3, 3))
        simulated = [step for step in range(T) if not tape.skipped[step]]
        K = self.scene.solver.checkpoint_every
        segments = [simulated[i : i + K] for i in range(0, len(simulated), K)]
        bar = tqdm(
            total=len(simulated), desc="back-propagating", unit="step", disable=not progress, leave=False
        )
        for slot in range(len(segments) - 1, -1, -1):
            segment = segments[slot]
            # re-run the segment from its checkpoint, keeping the state at each of its steps that the
            # forward did not keep whole (those come first: the kept ones are the run's last)
            replayed = [step for step in segment if step not in tape.kept]
            if replayed:
                k.load_checkpoint(0, tape.chunks[slot // CHECKPOINT_CHUNK], slot % CHECKPOINT_CHUNK)
            for j, step in enumerate(replayed):
                k.save_checkpoint(0, self._segment_store, j)
                if j < len(replayed) - 1:
                    self._set_tool_poses(*self._step_poses(tape, step))
                    self._set_sleep(tape, step)
                    self._advance_step()
            for j in range(len(segment) - 1, -1, -1):
                self._backward_step(tape, segment[j], j, grad_P, grad_R)
                bar.update()
        bar.close()
        initial_x = k.x.grad.to_numpy()[0].astype(float)
        initial_v = k.v.grad.to_numpy()[0].astype(float)
        k.load_checkpoint(0, tape.final, 0)  # the replay overwrote the final state; put it back
        # the adjoints leave the material gradients per particle (see `MPMKernels.particle_params`)
        g_params = k.particle_params.grad.to_numpy().astype(float)
        g_mu = [np.atleast_1d(f.grad.to_numpy()).astype(float) for f in self._mu_fields]
        out: list[SimGradients | None] = []
        for e in range(given):
            if self.env_errors[e] is not None:
                out.append(None)
                continue
            sl, L = slice(e * N, (e + 1) * N), len(tape.controls[e]) * n + 1
            g_controls, g_pose = pose_vjp(
                tape.rotvec0[e], tape.controls[e], n, tape.R[e, :L], grad_P[e, :L], grad_R[e, :L]
            )
            m = self._scenes[e].material
            g_e = g_params[sl].sum(axis=0)
            material = {
                name: float(g_e[i]) * scale  # d/d(field) = d/d(kernel value) · d(kernel value)/d(field)
                for i, (name, (_, scale)) in enumerate(
                    zip(m.parameter_names(), m.kernel_values(), strict=True)
                )
            }
            grads = SimGradients(
                controls=g_controls,
                initial_pose=g_pose,
                material=material,
                initial_x=initial_x[sl],
                initial_v=initial_v[sl],
                friction={name: float(g[e]) for name, g in zip(FRICTIONS, g_mu, strict=True)},
            )
            for name, value in [
                ("controls", g_controls),
                ("initial_pose", g_pose),
                ("initial_x", grads.initial_x),
            ]:
                if not np.all(np.isfinite(value)):
                    where = f" (environment {e})" if B > 1 else ""
                    raise SimulationError(f"backward produced non-finite gradients for {name}{where}")
            out.append(grads)
        return out

    @property
    def _mu_fields(self) -> tuple:
        """The kernels' friction fields, in `FRICTIONS` order."""
        return self.k.tool_mu, self.k.wall_mu, self.k.floor_mu

    def _step_poses(self, tape: _Tape, step: int) -> tuple[np.ndarray, np.ndarray]:
        lo, n = step * self.k.n_sub, self.k.n_sub
        return tape.P[:, lo : lo + n + 1], tape.R[:, lo : lo + n + 1]

    def _backward_step(self, tape: _Tape, step: int, j: int, grad_P: np.ndarray, grad_R: np.ndarray) -> None:
        """Adjoint of one simulated step: the incoming adjoint sits in frame 0's gradients and leaves
        as the adjoint of the step's start state in frame 0 again. A step the forward kept whole
        (`_Tape.kept`) is reversed from its tape entry; any other is replayed from slot ``j`` of the
        segment store (`_replay_and_reverse`)."""
        k, n = self.k, self.k.n_sub
        self._set_tool_poses(*self._step_poses(tape, step))
        k.tool_p.grad.fill(0.0)
        k.tool_R.grad.fill(0.0)
        if n % 2:  # the incoming adjoint belongs to frame 1, where an odd step's last substep writes
            k.move_grad(0, 1)
        self._set_sleep(tape, step)
        if k.sleep:  # summed by the step's substep adjoints (`MPMKernels.p2g_adjoint`)
            k.sleep_mv.grad.fill(0.0)
            k.sleep_m.grad.fill(0.0)
        if step in tape.kept:
            self._reverse_kept(tape.kept[step])
        else:
            self._replay_and_reverse(j)
        if step in tape.asleep:
            k.refresh_sleep_grad()  # the frozen particles' share of the grid, reversed
        lo = step * n
        grad_P[:, lo : lo + n + 1] += k.tool_p.grad.to_numpy()
        grad_R[:, lo : lo + n + 1] += k.tool_R.grad.to_numpy()

    def _set_sleep(self, tape: _Tape, step: int) -> None:
        """Which particles were frozen through ``step`` (as the forward decided), for its replay or
        adjoint."""
        if not self.k.sleep:
            return
        asleep = tape.asleep.get(step)
        self.k.asleep.from_numpy(
            np.zeros(self.k.NP, np.int32) if asleep is None else asleep.astype(np.int32)
        )

    def _reverse_kept(self, entry: int) -> None:
        """The substeps of a step on tape entry ``entry`` reversed from their rows of the entry."""
        k, slots = self.k, self._tape_entry(entry)
        for s in range(k.n_sub - 1, -1, -1):
            k.substep_grad(s % 2, s, slots, s)

    def _replay_and_reverse(self, j: int) -> None:
        """The substeps before the last window are run once from slot ``j`` of the segment store to
        save each window's start; then, last window first, each window is replayed into the replay
        window (values only) and its substeps reversed."""
        k, n, W = self.k, self.k.n_sub, self.k.window
        if self._window is None:  # allocated by the first replay: a run kept whole on the tape needs none
            self._window = k.new_slots(W)
        k.load_checkpoint(0, self._segment_store, j)
        if k.sleep:
            k.refresh_sleep()  # the frozen share of the step being replayed (`_set_sleep`'s particles)
        starts = list(range(0, n, W))
        for s in range(starts[-1]):
            if s % W == 0:
                k.save_checkpoint(s % 2, self._window_starts, s // W)
            k.substep(s % 2, s)
        for w in range(len(starts) - 1, -1, -1):
            lo, hi = starts[w], min(starts[w] + W, n)
            if w < len(starts) - 1:
                k.load_checkpoint(lo % 2, self._window_starts, w)
            for s in range(lo, hi):
                k.substep(s % 2, s, self._window, s - lo)
            for s in range(hi - 1, lo - 1, -1):
                k.substep_grad(s % 2, s, self._window, s - lo)

    # ------------------------------------------------------------------ resources

    def memory_bytes(self) -> dict[str, int]:
        """Bytes of simulator storage, all environments together: fields (values, gradients, the
        replay window once a recorded run allocated it), the last run's checkpoints and the tape
        (`SolverConfig.tape_memory_mb`: entries allocated so far)."""
        segment = (  # the segment store, the window starts and the rest state
            (self.scene.solver.checkpoint_every + self._n_windows + 1)
            * self.k.NP
            * STATE_WIDTH
            * np.dtype(self._np_dtype).itemsize
        )
        window = 0 if self._window is None else self.k.slot_bytes(self.k.window)
        return {
            "fields": self.k.field_bytes + segment + window,
            "checkpoints": self.stats.checkpoint_bytes,
            "tape": len(self._tape_entries) * self.tape_step_bytes,
        }

    def close(self) -> None:
        """Close this simulator: its tape is freed, its kernels and fields go to `kernel_pool` for the
        next simulator of the same layout (`kernel_pool.clear` frees them; the runtime stays up)."""
        if not self._closed:
            self._tape = None
            self._tape_entries = []
            self._window = None
            kernel_pool.release(self._pool_key, self.k)
            self._closed = True

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
