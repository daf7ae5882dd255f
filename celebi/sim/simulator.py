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
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import taichi as ti
from scipy.spatial.transform import Rotation
from tqdm.auto import tqdm

from celebi.errors import ConfigError, SimulationError
from celebi.geometry import Pose
from celebi.sim import kernel_pool
from celebi.sim.config import SceneConfig, load_scene, with_overrides
from celebi.sim.kernels import STATE_WIDTH, MPMKernels, ReplaySlots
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
    checkpointed, steps kept whole on the tape, wall time, bytes allocated for checkpoints."""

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
    controls: np.ndarray
    position0: np.ndarray
    rotvec0: np.ndarray
    R: np.ndarray
    P: np.ndarray
    skipped: list[bool] = field(default_factory=list)
    asleep: dict[int, np.ndarray] = field(default_factory=dict)  # step → which particles slept (solver.sleep)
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


class Simulator:
    """MLS-MPM sand in a container, moved by a kinematic shovel.

    Example::

        sim = Simulator(load_scene(), precision="f64")
        sim.run(controls, requires_grad=True)        # controls: (T, 6), see celebi.sim.kinematics
        grads = sim.backward(grad_x=dloss_dx)        # dloss_dx: (N, 3) for a loss of the final positions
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
    ):
        self.scene = scene if scene is not None else load_scene()
        self.runtime = ensure_runtime(arch, precision, deterministic)
        self._np_dtype = np.float64 if precision == "f64" else np.float32
        self._initial_particles, self._particle_volume = self._initial_state(particles, particle_volume)
        self.n_particles = len(self._initial_particles)
        # kernels of a closed simulator of the same layout, if one waits (no compiling: `kernel_pool`)
        self._pool_key, self.k = kernel_pool.acquire(self.scene, self.n_particles, self.runtime.dtype)
        self._segment_store = ti.ndarray(
            self.runtime.dtype, shape=(self.scene.solver.checkpoint_every, self.n_particles, STATE_WIDTH)
        )
        self._window_starts = ti.ndarray(
            self.runtime.dtype, shape=(self._n_windows, self.n_particles, STATE_WIDTH)
        )
        self._rest = ti.ndarray(self.runtime.dtype, shape=(1, self.n_particles, STATE_WIDTH))
        self._rest_source: np.ndarray | None = None  # the particles self._rest was settled from
        self._rest_is_equilibrium = False  # whether self._rest was seen to stay at rest
        self._at_rest = False  # whether the current soil is known to be an equilibrium (see `run`)
        self.stats = RunStats()
        self._tape: _Tape | None = None
        self._tape_entries: list[ReplaySlots] = []  # one step's substeps each
        self._window: ReplaySlots | None = None  # the replay window, from the first replay on
        self._closed = False
        self.set_material(self.scene.material)
        self._write_friction()
        self.reset(progress=progress)

    # ------------------------------------------------------------------ set-up

    @property
    def _n_windows(self) -> int:
        return -(-self.k.n_sub // self.k.window)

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

    def set_material(self, material: Material | dict) -> None:
        """Change material parameters (validated with the rest of the scene, incl. time-step stability):
        a dict of fields to change, or a whole material of the same model.

        The model itself is compiled into the kernels: another model needs a new Simulator. The current
        soil state is kept; the next `reset` settles the soil again under the new material.
        """
        k, model = self._live(), self.scene.material.model
        values = material.model_dump() if isinstance(material, Material) else dict(material)
        if values.get("model", model) != model:
            raise ConfigError(
                f"this simulator is compiled for material model {model!r}; build a new Simulator for "
                f"{values['model']!r}"
            )
        self.scene = with_overrides(self.scene, material=values)
        for i, (value, _) in enumerate(self.scene.material.kernel_values()):
            k.params[i] = value
        k.copy_params_to_particles()
        k.p_vol[None] = self._particle_volume
        self._rest_source = None
        self._tape = None

    @property
    def friction(self) -> dict[str, float]:
        """The Coulomb coefficients in use, keyed by `FRICTIONS`."""
        c = self.scene.container
        return {"tool": self.scene.tool.friction, "wall": c.friction, "floor": c.floor_coefficient}

    def set_friction(self, tool: float | None = None, wall: float | None = None,
                     floor: float | None = None) -> None:
        """Change Coulomb coefficients (None: keep): soil–``tool``, soil–``wall`` (and the lid) and
        soil–``floor``. Run-time parameters (no compiling), with gradients in `SimGradients.friction`.

        Each coefficient is its own parameter: ``wall`` leaves the floor as it is, even where the
        scene's floor followed the walls. As with `set_material`, the next `reset` settles the soil
        again (the walls and the floor hold it as it settles)."""
        self._live()
        values = {"tool": tool, "wall": wall, "floor": floor}
        for name, value in values.items():
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"set_friction: {name} must be a finite Coulomb coefficient >= 0, "
                                  f"got {value}")
        container = {}
        if wall is not None:
            container["friction"] = float(wall)
            if floor is None and self.scene.container.floor_friction is None:
                container["floor_friction"] = self.scene.container.floor_coefficient  # the floor stays
        if floor is not None:
            container["floor_friction"] = float(floor)
        sections = {"container": container} if container else {}
        if tool is not None:
            sections["tool"] = {"friction": float(tool)}
        if sections:
            self.scene = with_overrides(self.scene, **sections)
            self._write_friction()
            self._rest_source = None
            self._tape = None

    def _write_friction(self) -> None:
        k, mu = self.k, self.friction
        k.tool_mu[None], k.wall_mu[None], k.floor_mu[None] = mu["tool"], mu["wall"], mu["floor"]

    def reset(
        self, particles: np.ndarray | None = None, tool_pose: Pose | None = None, progress: bool = False
    ) -> None:
        """Settled soil from ``particles`` (default: the initial particles), the tool at ``tool_pose``.

        The soil is settled once (``soil.settle_steps``, with a progress bar if ``progress``) and
        kept: resetting to the same particles under the same material restores that rest state
        without simulating again.
        """
        k = self._live()
        x = self._initial_particles if particles is None else self._check_particles(particles)
        if len(x) != self.n_particles:
            raise ConfigError(
                f"particles has {len(x)} rows but this simulator was built for {self.n_particles}; "
                "build a new Simulator for a different particle count"
            )
        if self._rest_source is None or not np.array_equal(x, self._rest_source):
            self._settle(x, progress)
        k.load_checkpoint(0, self._rest, 0)
        self._at_rest = self._rest_is_equilibrium
        self._wake_all(calm=self._at_rest)
        pose = (
            tool_pose if tool_pose is not None else Pose(self.scene.tool.position, self.scene.tool.rotvec)
        )
        self._position = np.array(pose.position, dtype=float)
        self._rotation = pose.rotation
        self._tape = None

    def _settle(self, x: np.ndarray, progress: bool) -> None:
        """Unstressed particles at ``x``, simulated alone for ``soil.settle_steps`` steps and then
        stopped (v = C = 0), become the rest state that `reset` restores."""
        k, steps = self.k, self.scene.soil.settle_steps
        self._wake_all(calm=False)
        frames = np.zeros((2, self.n_particles, 3), dtype=self._np_dtype)
        frames[0] = x
        k.x.from_numpy(frames)
        k.v.fill(0.0)
        k.C.fill(0.0)
        eye = np.broadcast_to(np.eye(3, dtype=self._np_dtype), (2, self.n_particles, 3, 3)).copy()
        k.F.from_numpy(eye)
        k.Jp.fill(0.0)
        speed = math.inf
        if steps:
            self._set_tool_poses(*self._parked_poses())
            for _ in tqdm(range(steps), desc="settling soil", unit="step", disable=not progress, leave=False):
                self._advance_step()
            speed = self._probe_speed(f"while the soil settled ({steps} steps)")
            k.v.fill(0.0)
            k.C.fill(0.0)
            logger.debug("soil settled in %d steps; fastest particle %.2g m/s before stopping", steps, speed)
        k.save_checkpoint(0, self._rest, 0)
        self._rest_source = x.copy()
        # Settled soil that had come to rest is an equilibrium; sampled soil (F = I) is not, however
        # still: under gravity it moves on its first step.
        self._rest_is_equilibrium = steps > 0 and speed < self.scene.solver.rest_speed

    def _wake_all(self, calm: bool) -> None:
        """Every particle awake; soil known to be an equilibrium counts as calm at this step boundary
        (it sleeps after its first simulated step away from the tool and from moving soil)."""
        self.k.asleep.fill(0)
        self.k.calm.fill(1 if calm else 0)
        self.k.sleep_mv.fill(0.0)
        self.k.sleep_m.fill(0.0)

    def _parked_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Tool poses of one step with the tool held above the container, out of every node's reach."""
        size, dx = np.array(self.scene.container.size), self.scene.grid.dx
        clearance = self.k.geometry.bounding_radius + (self.scene.solver.free_air_margin_cells + 2) * dx
        park = np.array([size[0] / 2, size[1] / 2, size[2] + clearance])
        n = self.k.n_sub
        return np.tile(park, (n + 1, 1)), np.tile(np.eye(3), (n + 1, 1, 1))

    # ------------------------------------------------------------------ state

    @property
    def initial_particles(self) -> np.ndarray:
        """The particles (m, container frame) that `reset` settles by default (a copy)."""
        return self._initial_particles.copy()

    @property
    def tool_pose(self) -> Pose:
        return Pose(tuple(self._position), tuple(Rotation.from_matrix(self._rotation).as_rotvec()))

    def particles(self) -> np.ndarray:
        """Current particle positions (N×3, metres, container frame)."""
        return self._live().x.to_numpy()[0].astype(float)

    def state(self) -> SimState:
        k = self._live()
        return SimState(
            x=k.x.to_numpy()[0].astype(float), v=k.v.to_numpy()[0].astype(float), tool_pose=self.tool_pose
        )

    # ------------------------------------------------------------------ forward

    def _set_tool_poses(self, P: np.ndarray, R: np.ndarray) -> None:
        self.k.tool_p.from_numpy(P.astype(self._np_dtype))
        self.k.tool_R.from_numpy(R.astype(self._np_dtype))

    def _probe_speed(self, when: str) -> float:
        """Fastest particle speed (m/s); probes the tool distance too. Raises on divergence."""
        k, limit = self.k, self.scene.solver.max_speed
        k.probe(0)
        speed = math.sqrt(max(float(k.max_speed2[None]), 0.0))
        if not math.isfinite(speed) or speed > limit:
            raise SimulationError(
                f"simulation diverged {when}: particle speed {speed} m/s exceeds "
                f"solver.max_speed = {limit} m/s (time step too large for the material?)"
            )
        return speed

    def _probe_step(self, step: int, control: np.ndarray) -> tuple[bool, bool, float]:
        """Probe the soil before a step: (the tool stays out of the soil's reach during the step, every
        particle is slower than ``rest_speed``, that reach in m: the free-air margin plus the tool's
        sweep over the step). Raises on divergence."""
        solver = self.scene.solver
        speed = self._probe_speed(f"before step {step}")
        sweep = float(
            np.linalg.norm(control[:3]) + np.linalg.norm(control[3:]) * self.k.geometry.bounding_radius
        )
        reach = solver.free_air_margin_cells * self.scene.grid.dx + sweep
        return float(self.k.min_dist[None]) > reach, speed < solver.rest_speed, reach

    def _save_checkpoint(self, tape: _Tape) -> None:
        """Store the state at the start of a simulated step (every ``checkpoint_every``-th of them)."""
        chunk, slot = divmod(tape.n_saved, CHECKPOINT_CHUNK)
        if chunk == len(tape.chunks):
            tape.chunks.append(
                ti.ndarray(self.runtime.dtype, shape=(CHECKPOINT_CHUNK, self.n_particles, STATE_WIDTH))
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
        """The substeps of one step (after the sleeping particles' share of the grid, with
        ``solver.sleep``); with a tape ``entry`` each is recorded onto its row of the entry."""
        k, n = self.k, self.k.n_sub
        if self.scene.solver.sleep:
            k.refresh_sleep()
        slots = None if entry is None else self._tape_entry(entry)
        for s in range(n):
            k.substep(s % 2, s, slots, s)
        if n % 2:
            k.copy_frame(1, 0)

    def run(self, controls: np.ndarray, requires_grad: bool = False, progress: bool = False) -> SimState:
        """Advance one control step per row of ``controls`` (T×6) from the current state.

        With ``requires_grad`` the run is recorded for one following `backward`; its last simulated
        steps stay whole on the tape, as many as ``solver.tape_memory_mb`` holds, so that the backward
        need not replay them.
        """
        k = self._live()
        controls = np.asarray(controls, dtype=float)
        if controls.ndim != 2 or controls.shape[1] != 6:
            raise ConfigError(f"controls must have shape (T, 6), got {controls.shape}")
        n = k.n_sub
        rotvec0 = Rotation.from_matrix(self._rotation).as_rotvec()
        P, R = substep_poses(self._position, rotvec0, controls, n)
        tape = None
        if requires_grad:
            capacity = int(self.scene.solver.tape_memory_mb * 2**20 // self.tape_step_bytes)
            tape = _Tape(controls.copy(), self._position.copy(), rotvec0, R, P, capacity=capacity)
        self._tape = None
        stats = RunStats(steps=len(controls))
        t0 = time.perf_counter()
        # Free air: a step is skipped only while the tool is out of reach and the soil is known to be
        # an equilibrium — settled soil, or soil that stayed slow through a whole simulated free-air
        # step. Slow alone is not enough: sampled or reconstructed soil starts at v = 0 and falls.
        on_trial = False  # the last step was simulated in free air, starting slow
        for step in tqdm(
            range(len(controls)), desc="simulating", unit="step", disable=not progress, leave=False
        ):
            self._set_tool_poses(P[step * n : step * n + n + 1], R[step * n : step * n + n + 1])
            far, slow, reach = self._probe_step(step, controls[step])
            self._at_rest = far and slow and (self._at_rest or on_trial)
            skipped = self.scene.solver.free_air_skip and self._at_rest
            on_trial = far and slow and not skipped
            awake = self.n_particles
            if self.scene.solver.sleep and not skipped:
                sleep_reach = reach + self.scene.solver.sleep_margin_cells * self.scene.grid.dx
                k.update_sleep(sleep_reach, self.scene.solver.rest_speed)
                awake = int(k.n_awake[None])
                skipped = awake == 0  # every particle sleeps: nothing moves but the tool
                if tape is not None and not skipped and awake < self.n_particles:
                    tape.asleep[step] = k.asleep.to_numpy().astype(bool)
            if not skipped:
                if tape is not None and stats.simulated_steps % self.scene.solver.checkpoint_every == 0:
                    self._save_checkpoint(tape)
                stats.simulated_steps += 1
                stats.awake_particle_steps += awake
                self._advance_step(tape.keep(step) if tape is not None and tape.capacity else None)
            if tape is not None:
                tape.skipped.append(skipped)
            if skipped:
                stats.skipped_at.append(step)
        ti.sync()
        stats.wall_s = time.perf_counter() - t0
        if tape is not None:
            stats.checkpoints = tape.n_saved
            stats.taped_steps = len(tape.kept)
            tape.final = ti.ndarray(self.runtime.dtype, shape=(1, self.n_particles, STATE_WIDTH))
            k.save_checkpoint(0, tape.final, 0)
            stats.checkpoint_bytes = (
                (len(tape.chunks) * CHECKPOINT_CHUNK + 1)
                * self.n_particles
                * STATE_WIDTH
                * np.dtype(self._np_dtype).itemsize
            )
        self.stats = stats
        self._position, self._rotation = P[-1].copy(), R[-1].copy()
        self._tape = tape
        state = self.state()
        if not np.all(np.isfinite(state.x)):
            raise SimulationError("simulation produced non-finite particle positions")
        return state

    # ------------------------------------------------------------------ backward

    def backward(
        self, grad_x: np.ndarray, grad_v: np.ndarray | None = None, progress: bool = False
    ) -> SimGradients:
        """Gradients of a loss L(x_T, v_T) of the final state, given dL/dx_T (and optionally dL/dv_T)."""
        k = self._live()
        tape = self._tape
        if tape is None:
            raise SimulationError("backward() needs a preceding run(..., requires_grad=True) on this state")
        seeds = []
        for name, g in (("grad_x", grad_x), ("grad_v", grad_v)):
            g = np.zeros((self.n_particles, 3)) if g is None else np.asarray(g, dtype=float)
            if g.shape != (self.n_particles, 3) or not np.all(np.isfinite(g)):
                raise ConfigError(
                    f"{name} must be a finite array of shape ({self.n_particles}, 3), got {g.shape}"
                )
            seeds.append(g)
        # Seed the adjoint of the final state in frame 0's gradients (replays overwrite values only).
        for fld in (k.x, k.v, k.C, k.F, k.Jp, k.particle_params, k.tool_p, k.tool_R, *self._mu_fields):
            fld.grad.fill(0.0)
        for fld, g in ((k.x, seeds[0]), (k.v, seeds[1])):
            frames = np.zeros((2, self.n_particles, 3), dtype=self._np_dtype)
            frames[0] = g
            fld.grad.from_numpy(frames)

        n, T = k.n_sub, len(tape.controls)
        grad_P = np.zeros((T * n + 1, 3))
        grad_R = np.zeros((T * n + 1, 3, 3))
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
        g_controls, g_pose = pose_vjp(tape.rotvec0, tape.controls, n, tape.R, grad_P, grad_R)
        m = self.scene.material
        # the adjoints leave the material gradients per particle (see `MPMKernels.particle_params`)
        g_params = k.particle_params.grad.to_numpy().astype(float).sum(axis=0)
        material = {
            name: float(g_params[i]) * scale  # d/d(field) = d/d(kernel value) · d(kernel value)/d(field)
            for i, (name, (_, scale)) in enumerate(zip(m.parameter_names(), m.kernel_values(), strict=True))
        }
        grads = SimGradients(
            controls=g_controls,
            initial_pose=g_pose,
            material=material,
            initial_x=initial_x,
            initial_v=initial_v,
            friction={name: float(f.grad[None]) for name, f in zip(FRICTIONS, self._mu_fields, strict=True)},
        )
        for name, value in [
            ("controls", g_controls),
            ("initial_pose", g_pose),
            ("initial_x", grads.initial_x),
        ]:
            if not np.all(np.isfinite(value)):
                raise SimulationError(f"backward produced non-finite gradients for {name}")
        return grads

    @property
    def _mu_fields(self) -> tuple:
        """The kernels' friction fields, in `FRICTIONS` order."""
        return self.k.tool_mu, self.k.wall_mu, self.k.floor_mu

    def _step_poses(self, tape: _Tape, step: int) -> tuple[np.ndarray, np.ndarray]:
        lo, n = step * self.k.n_sub, self.k.n_sub
        return tape.P[lo : lo + n + 1], tape.R[lo : lo + n + 1]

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
        if self.scene.solver.sleep:  # summed by the step's substep adjoints (`MPMKernels.p2g_adjoint`)
            k.sleep_mv.grad.fill(0.0)
            k.sleep_m.grad.fill(0.0)
        if step in tape.kept:
            self._reverse_kept(tape.kept[step])
        else:
            self._replay_and_reverse(j)
        if step in tape.asleep:
            k.refresh_sleep_grad()  # the sleeping particles' share of the grid, reversed
        lo = step * n
        grad_P[lo : lo + n + 1] += k.tool_p.grad.to_numpy()
        grad_R[lo : lo + n + 1] += k.tool_R.grad.to_numpy()

    def _set_sleep(self, tape: _Tape, step: int) -> None:
        """Which particles slept through ``step`` (as the forward decided), for its replay or adjoint."""
        if not self.scene.solver.sleep:
            return
        asleep = tape.asleep.get(step)
        self.k.asleep.from_numpy(
            np.zeros(self.n_particles, np.int32) if asleep is None else asleep.astype(np.int32)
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
        if self.scene.solver.sleep:
            k.refresh_sleep()  # the sleeping share of the step being replayed (`_set_sleep`'s particles)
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
        """Bytes of simulator storage: fields (values, gradients, the replay window once a recorded
        run allocated it), the last run's checkpoints and the tape (`SolverConfig.tape_memory_mb`:
        entries allocated so far)."""
        segment = (  # the segment store, the window starts and the rest state
            (self.scene.solver.checkpoint_every + self._n_windows + 1)
            * self.n_particles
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
