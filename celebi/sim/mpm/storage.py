"""The fields of a batch of environments of one scene layout, and the constants of their layout.

A batch of B environments is one set of fields: particle fields hold the B environments' particles
one environment after the other (particle p belongs to environment p // N), and the grid holds B
copies of one environment's grid side by side along x (node I belongs to environment I_x // n_x).
Every environment's grid has GRID_PAD cells beyond its walls, wider than a particle's stencil
reaches, so no stencil crosses into a neighbour: the environments share kernel launches, never a
node. Per-environment values (tool poses, Coulomb coefficients, material parameters, sleep and
probe results) are indexed by the environment. B = 1 is the single-environment simulator.
"""

# (no `from __future__ import annotations`: Taichi reads kernel annotations at definition time)

import os
from dataclasses import dataclass

import numpy as np
import taichi as ti

from celebi.errors import ConfigError
from celebi.sim.config import SceneConfig
from celebi.sim.shovel import ShovelGeometry
from celebi.sim.svd import make_svd

#: the container's Coulomb coefficients, which are run-time parameters (`Storage.wall_mu`, ...)
FRICTION_FIELDS = ("friction", "floor_friction")
GRID_PAD = 3  # cells of grid beyond each container wall: room for the B-spline stencil
MASS_EPS = 1e-12  # (kg) node masses are floored at this before momentum is divided by them
WALL_TOL_CELLS = 1e-3  # (cells) a grid node this close to a wall is on it
PENETRATION_RAMP = 0.1  # (cells) depth over which a particle inside the tool comes under full friction
STATE_WIDTH = 25  # floats per particle in a checkpoint: x 3, v 3, C 9, F 9, Jp 1
# a particle's replay slot: the state, then U 9, V 9, σ 3, ε' 3, τ 3, v_pic 3 (first columns of each)
SLOT_U = STATE_WIDTH
SLOT_V = SLOT_U + 9
SLOT_SIG = SLOT_V + 9
SLOT_EPS = SLOT_SIG + 3
SLOT_STRESS = SLOT_EPS + 3
SLOT_VPIC = SLOT_STRESS + 3
SLOT_WIDTH = SLOT_VPIC + 3  # floats per particle in a replay slot
SLOT_MV, SLOT_M, SLOT_GRID_V = 0, 3, 4  # columns of a grid node's replay slot ...
SLOT_NODE_WIDTH = 7  # ... of momentum 3, mass 1, velocity 3
SLAB_CELLS = 2  # (cells along x) slabs of the atomic-free scatters: alternate slabs have disjoint stencils
# Taichi's CPU range-for hands each of its threads one contiguous block of at least this many
# iterations (its make_cpu_multithreaded_range_for pass), so a loop over a few slabs runs on one
# thread: the slab loops give each slab this many iterations, all but its first empty
CPU_MIN_BLOCK = 512
# what `update_sleep` does with an environment's particles (`Storage.env_mode`)
ENV_SLEEP = 0  # the sleeping rule (solver.sleep): calm particles sleep
ENV_AWAKE = 1  # every particle awake (a batch whose scene does not sleep)
ENV_HELD = 2  # every particle frozen: the environment is not simulated this step (free air, finished)


SCATTER_MODES = ("auto", "slabs", "atomic")


def scatter_mode(on_cpu: bool) -> str:
    """How P2G and the gather's adjoint scatter: ``CELEBI_SCATTER`` (``auto``: slab-coloured without
    atomics on a CPU, atomic adds on a GPU; ``slabs`` or ``atomic`` force one, e.g. to test the GPU's
    scheme on a CPU). Compiled in (`kernel_pool` keys on it)."""
    mode = os.environ.get("CELEBI_SCATTER", "auto").strip() or "auto"
    if mode not in SCATTER_MODES:
        raise ConfigError(f"CELEBI_SCATTER must be one of {', '.join(SCATTER_MODES)}, got {mode!r}")
    return ("slabs" if on_cpu else "atomic") if mode == "auto" else mode


@dataclass(frozen=True)
class ReplaySlots:
    """Rows of recorded substeps, each what one substep's adjoint reads: ``particles`` (rows, B·N,
    SLOT_WIDTH) and ``nodes`` (rows, *grid_shape, SLOT_NODE_WIDTH), Taichi ndarrays. Kernels take
    them as arguments, so a substep records straight onto whichever rows the simulator hands it."""

    particles: object
    nodes: object


class Storage:
    """Fields of ``n_envs`` environments of one scene with ``n_particles`` particles each."""

    @staticmethod
    def compiled_scene(scene: SceneConfig) -> dict:
        """The part of ``scene`` that the constructor compiles in (keep the two in step): all of it
        but the tool's pose, the Coulomb frictions (fields, `set_friction`), the soil's sampling and
        the solver's run-time options, which the simulator sets at run time. The material stays
        whole: its functions may close over its values. `kernel_pool` reuses kernels by this."""
        data = scene.model_dump(mode="json")
        data["tool"] = {k: v for k, v in data["tool"].items() if k not in ("position", "rotvec", "friction")}
        data["container"] = {k: v for k, v in data["container"].items() if k not in FRICTION_FIELDS}
        data.pop("soil")
        data["solver"] = {k: data["solver"][k] for k in ("replay_window", "sleep")}
        return data

    def __init__(self, scene: SceneConfig, n_particles: int, dtype, n_envs: int = 1):
        """``scene.solver.replay_window``: the substeps a replay window holds (the warm-started SVD
        restarts at each window's first substep)."""
        self.scene = scene
        self.n_envs = int(n_envs)
        self.N = int(n_particles)  # particles per environment
        self.NP = self.n_envs * self.N  # particles of the batch
        self.dtype = dtype
        self.n_sub = scene.time.substeps
        self.dx = scene.grid.dx
        self.inv_dx = 1.0 / self.dx
        self.dt = scene.time.dt_sub
        self.size = tuple(float(s) for s in scene.container.size)
        self.env_grid_shape = tuple(int(np.ceil(s / self.dx - 1e-9)) + 2 * GRID_PAD + 1 for s in self.size)
        self.env_nx = self.env_grid_shape[0]
        self.grid_shape = (self.n_envs * self.env_nx, *self.env_grid_shape[1:])  # the batch's grid
        self.origin = -GRID_PAD * self.dx
        self.wall_tol = WALL_TOL_CELLS * self.dx
        self.geometry = ShovelGeometry.from_config(scene.tool)
        self.sdf = self.geometry.make_sdf()
        lo, hi = self.geometry.bounds
        self.tool_centre = tuple((a + b) / 2 for a, b in zip(lo, hi, strict=True))  # tool frame, m
        self.tool_half = tuple((b - a) / 2 for a, b in zip(lo, hi, strict=True))
        self.gravity = scene.time.gravity
        self.skin = scene.tool.contact_skin * self.dx
        self.band = max(self.skin, 0.05 * self.dx)  # width of the fade-out beyond the skin
        self.boundary = scene.container.boundary
        self.svd = make_svd(dtype)
        self.svd_eps = 1e-12 if dtype == ti.f64 else 1e-6
        self.window = min(scene.solver.replay_window, self.n_sub)
        self.n_slabs = -(-self.grid_shape[0] // SLAB_CELLS)
        cfg = ti.lang.impl.current_cfg()
        on_cpu = cfg.arch in (ti.x64, ti.arm64)
        self.slab_threads = cfg.cpu_max_num_threads if on_cpu else 1  # see `slab_at`
        self.slab_spread = CPU_MIN_BLOCK if on_cpu else 1
        # On a GPU the slab-coloured scatters run nearly serially (a slab per thread, a few dozen
        # threads): there every particle scatters with atomic adds instead, all in parallel
        self.atomic_scatter = scatter_mode(on_cpu) == "atomic"
        # compiled in: without it the substep has no code for frozen particles. A batch always has it:
        # an environment that is not simulated in a step (free air, finished) is frozen whole
        self.sleep = scene.solver.sleep or self.n_envs > 1
        self.n_params = len(scene.material.parameter_names())
        self._place_fields()
        self.slab_loop.from_numpy(np.array([self.slab_loop_length(c) for c in range(2)], dtype=np.int32))
        f = dtype
        self.no_slots = ReplaySlots(  # for substeps that record nothing (row < 0): never written
            ti.ndarray(f, shape=(1, 1, SLOT_WIDTH)), ti.ndarray(f, shape=(1, 1, 1, 1, SLOT_NODE_WIDTH))
        )
        # the scene's material, compiled into the substep (the kernels never branch on material names)
        self.projection = scene.material.make_projection()
        self.principal_stress = scene.material.make_principal_stress()

    def _place_fields(self) -> None:
        f, NP, B, n_sub = self.dtype, self.NP, self.n_envs, self.n_sub
        self.x = ti.Vector.field(3, f, needs_grad=True)  # position (the environment's container frame)
        self.v = ti.Vector.field(3, f, needs_grad=True)  # velocity
        self.C = ti.Matrix.field(3, 3, f, needs_grad=True)  # APIC affine velocity
        self.F = ti.Matrix.field(3, 3, f, needs_grad=True)  # elastic deformation gradient
        self.Jp = ti.field(f, needs_grad=True)  # log-volume gained in tension (volume correction)
        self.U = ti.Matrix.field(3, 3, f, needs_grad=True)  # SVD of the trial deformation gradient
        self.V = ti.Matrix.field(3, 3, f, needs_grad=True)
        self.sig = ti.Vector.field(3, f, needs_grad=True)  # singular values
        self.eps_new = ti.Vector.field(3, f, needs_grad=True)  # Hencky strain after the return map
        self.stress = ti.Vector.field(3, f, needs_grad=True)  # principal Kirchhoff stress: τ = U diag Uᵀ
        self.affine = ti.Matrix.field(3, 3, f)  # -Δt V⁰ (4/Δx²) τ + m C, scattered by p2g
        self.v_pic = ti.Vector.field(3, f, needs_grad=True)  # velocity gathered from the grid
        self.C_pic = ti.Matrix.field(3, 3, f, needs_grad=True)  # affine velocity gathered from the grid
        self.grid_mv = ti.Vector.field(3, f, needs_grad=True)  # grid momentum
        self.grid_m = ti.field(f, needs_grad=True)  # grid mass
        self.grid_v = ti.Vector.field(3, f, needs_grad=True)  # grid velocity after contact
        # per environment: tool position and rotation (columns: tool axes) at substeps 0..n_sub of a step
        self.tool_p = ti.Vector.field(3, f, needs_grad=True)
        self.tool_R = ti.Matrix.field(3, 3, f, needs_grad=True)
        self.p_start = ti.Vector.field(3, f, needs_grad=True)  # tool pose at the start of the substep ...
        self.R_start = ti.Matrix.field(3, 3, f, needs_grad=True)
        self.p_end = ti.Vector.field(3, f, needs_grad=True)  # ... and at its end
        self.R_end = ti.Matrix.field(3, 3, f, needs_grad=True)
        self.params = ti.field(f)  # material parameters per environment, in `Material.parameter_names` order
        # Coulomb coefficients soil–tool, soil–wall (and lid), soil–floor per environment: fields, so that
        # a new value needs no compiling and the derived contact adjoints sum dL/dμ (as the poses')
        self.tool_mu = ti.field(f, needs_grad=True)
        self.wall_mu = ti.field(f, needs_grad=True)
        self.floor_mu = ti.field(f, needs_grad=True)
        # ... and each particle's copy of its environment's parameters, which `material_kernel`'s
        # derived adjoint reads: the parameter gradients (the material's and `p2g_adjoint`'s density
        # term) land in the particle's own row (summed by `Simulator.backward`), not in one shared
        # accumulator that every thread's atomic adds would contend for (2.4× slower on two threads)
        self.particle_params = ti.Vector.field(self.n_params, f, needs_grad=True)
        self.p_vol = ti.field(f)
        self.v_tool = ti.Vector.field(3, f, needs_grad=True)  # velocity after tool contact (listed particles)
        self.grid_v_tool = ti.Vector.field(3, f, needs_grad=True)  # node velocity after tool contact (listed)
        self.tool_near = ti.field(ti.i32)  # 1 for particles in the tool list of the current substep
        self.node_near = ti.field(ti.i32)  # 1 for grid nodes in the tool list
        self.near_ids = ti.field(ti.i32)  # the tool list of particles ...
        self.near_nodes = ti.Vector.field(3, ti.i32)  # ... and of grid nodes
        self.n_near = ti.field(ti.i32)  # lengths of the two lists: particles, nodes
        self.slab_ids = ti.field(ti.i32)  # particles by the x-slab of their stencil's base node ...
        self.slab_count = ti.field(ti.i32)  # ... and how many in each slab
        self.slab_loop = ti.field(ti.i32)  # `slab_loop_length` per colour, read at run time (see there)
        self.asleep = ti.field(ti.i32)  # 1: the particle is frozen through the current step (`update_sleep`)
        self.calm = ti.field(ti.i32)  # step boundaries in a row at which it and its stencil were calm (≤ 2)
        self.node_hot = ti.field(ti.i32)  # 1: a particle faster than the rest speed scatters to this node
        self.sleep_mv = ti.Vector.field(3, f, needs_grad=True)  # the sleeping particles' (constant) share
        self.sleep_m = ti.field(f, needs_grad=True)  # of grid_mv and grid_m, scattered once per step
        self.env_mode = ti.field(ti.i32)  # per environment: ENV_SLEEP, ENV_AWAKE or ENV_HELD
        self.sleep_reach = ti.field(f)  # per environment: a sleeping particle's distance from the tool (m)
        self.n_awake = ti.field(ti.i32)  # per environment
        self.max_speed2 = ti.field(f)  # per environment (`probe`)
        self.min_dist = ti.field(f)

        fb = ti.FieldsBuilder()
        fb.dense(ti.ij, (2, NP)).place(self.x, self.v, self.C, self.F, self.Jp)
        fb.dense(ti.i, NP).place(self.U, self.V, self.sig, self.eps_new, self.stress)
        fb.dense(ti.i, NP).place(self.v_pic, self.C_pic, self.v_tool)
        fb.dense(ti.ijk, self.grid_shape).place(self.grid_mv, self.grid_m, self.grid_v, self.grid_v_tool)
        fb.dense(ti.i, NP).place(self.tool_near, self.near_ids)
        fb.dense(ti.ijk, self.grid_shape).place(self.node_near)
        fb.dense(ti.i, int(np.prod(self.grid_shape))).place(self.near_nodes)
        fb.dense(ti.i, 2).place(self.n_near)
        fb.dense(ti.ij, (self.n_slabs, NP)).place(self.slab_ids)
        fb.dense(ti.i, self.n_slabs).place(self.slab_count)
        fb.dense(ti.i, 2).place(self.slab_loop)
        fb.dense(ti.ij, (B, n_sub + 1)).place(self.tool_p, self.tool_R)
        per_env = fb.dense(ti.i, B) if B > 1 else fb  # one environment: 0-D fields, as they always were
        per_env.place(self.p_start, self.R_start, self.p_end, self.R_end)
        per_env.place(self.tool_mu, self.wall_mu, self.floor_mu)
        fb.dense(ti.ij, (B, self.n_params)).place(self.params)
        fb.dense(ti.i, NP).place(self.particle_params)
        fb.place(self.p_vol)
        fb.dense(ti.i, B).place(self.max_speed2, self.min_dist, self.sleep_reach)
        fb.dense(ti.ijk, self.grid_shape).place(self.sleep_mv, self.sleep_m)
        fb.lazy_grad()
        fb.dense(ti.i, NP).place(self.affine)
        fb.dense(ti.i, NP).place(self.asleep, self.calm)
        fb.dense(ti.ijk, self.grid_shape).place(self.node_hot)
        fb.dense(ti.i, B).place(self.n_awake, self.env_mode)
        self._tree = fb.finalize()

    def env_key(self, e: int):
        """The Python-scope index of environment ``e`` in the per-environment tool and friction
        fields: 0-D fields (``None``) in a batch of one, whose compiled arithmetic then stays what it
        was before batches (Taichi's optimiser treats a 0-D field's loads differently)."""
        return None if self.n_envs == 1 else e

    def destroy(self) -> None:
        self._tree.destroy()

    @property
    def float_bytes(self) -> int:
        return 8 if self.dtype == ti.f64 else 4

    @property
    def field_bytes(self) -> int:
        """Bytes held by these fields (values and gradients)."""
        per, NP, B = self.float_bytes, self.NP, self.n_envs
        grad_particle = 2 * NP * STATE_WIDTH + NP * (9 + 9 + 3 + 3 + 3 + 3 + 9 + 3 + self.n_params)
        nodes = int(np.prod(self.grid_shape))
        grid = nodes * 14
        tool = B * ((self.n_sub + 3) * 12 + 3)  # poses, and the three friction coefficients
        lists = 4 * (4 * NP + 5 * nodes + 5 + (NP + 1) * self.n_slabs + 2 * B)  # int32 lists and flags
        return per * (2 * (grad_particle + grid + tool) + 9 * NP + B * (self.n_params + 3)) + lists

    def new_slots(self, rows: int) -> ReplaySlots:
        """Replay slots for ``rows`` substeps (zeroed)."""
        return ReplaySlots(
            ti.ndarray(self.dtype, shape=(rows, self.NP, SLOT_WIDTH)),
            ti.ndarray(self.dtype, shape=(rows, *self.grid_shape, SLOT_NODE_WIDTH)),
        )

    def slot_bytes(self, rows: int) -> int:
        """Bytes of `new_slots` (``rows``)."""
        per = self.float_bytes
        return per * rows * (self.NP * SLOT_WIDTH + int(np.prod(self.grid_shape)) * SLOT_NODE_WIDTH)

    def slab_loop_length(self, colour: int) -> int:
        """Iterations of the loop over the slabs of one colour (``colour`` = 0: even slabs, 1: odd);
        `slab_at` maps them to slabs. The loops read it from `slab_loop` at run time: as a constant
        trip count it made LLVM spend 8 s more compiling the forward kernel of a tiny scene."""
        slabs = (self.n_slabs - colour + 1) // 2
        return -(-slabs // self.slab_threads) * self.slab_threads * self.slab_spread
