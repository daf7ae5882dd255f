"""MLS-MPM substep kernels and their storage, in the order of the paper's Algorithm 1.

One substep reads particle frame ``a`` and writes frame ``b = 1 - a``, at tool poses s → s+1
of the current step:

    trial_F, store_svd      F_tmp = (I + Δt C) F = U Σ Vᵀ (Jacobi, warm-started from the last V)
    return_map_and_stress   return map → F', Jp', Kirchhoff stress τ → affine = −Δt V⁰ (4/Δx²) τ + m C
    scatter                 P2G of momentum and mass to the 3×3×3 nodes
    free_velocity, node_contact, node_output
                            momentum → velocity, gravity, tool contact, container walls
    gather                  G2P of v and C
    particle_contact, advect
                            particle–tool projection, container clamp, move into frame b

The forward substep runs all of it in one kernel, `substep_kernel` (a kernel launch from Python
costs ~0.1 ms, a tenth of a small substep); it reads the tool's two poses from scalar fields,
where the adjoint kernels also accumulate the tool's gradient without contending for one
indexed entry (Taichi turns those sums into per-thread reductions).

The adjoint, `substep_grad`, is seven kernels. `adjoint_inputs` restores and recomputes what the
others read (and lists the particles and nodes near the tool); Taichi differentiates only the
material's own functions — its return map and principal stress on the singular values
(`material_kernel`: the material is the user's code) — the grid update with the listed nodes'
tool contact (`grid_velocity`) and the listed particles' (`tool_contact_particles`): the contact
runs over the listed items only, as Taichi's derived adjoint pays for a tool branch in every
iteration, taken or not. The stencil transfers, the stress update's assembly (F' = U exp(ε') Vᵀ,
τ = U diag(τᵢ) Uᵀ, affine), the SVD, the trial F and the advection have hand-written adjoints:
Taichi's derived adjoint of the unrolled 27-node stencil takes minutes to compile on a CPU, with
a non-unrolled loop Taichi 1.7 gets it wrong, and its derived adjoint of the whole stress update
took about four times as long as the hand-written assembly plus the derived material part
(Taichi's kernel profiler). A sleeping particle (`update_sleep`) is frozen, so in every substep
its adjoint is the copy's; the share of the grid it scattered once per step is reversed once per
step too (`refresh_sleep_grad`), from the gradient the substeps' grids summed into it.

Only two particle frames carry gradients. A recorded substep writes what its adjoint reads (input
state, SVD, the material's ε' and principal stress, gathered velocity, grid) into a row of
`ReplaySlots`, ndarrays that the simulator owns: a tape entry of a step kept whole, or the
value-only window of ``replay_window`` rows into which it replays the other steps from
checkpoints. Names follow the MLS-MPM equations (x, v, C, F, Jp; grid_mv, grid_m, grid_v; Xp,
base, fx, w, dpos, weight, affine).
"""

# (no `from __future__ import annotations`: Taichi reads kernel annotations at definition time)

from dataclasses import dataclass

import numpy as np
import taichi as ti

from celebi.sim.config import SceneConfig
from celebi.sim.materials.base import DENSITY, POISSON, YOUNGS
from celebi.sim.shovel import NORMAL_EPS, ShovelGeometry
from celebi.sim.svd import make_svd

#: the container's Coulomb coefficients, which are run-time parameters (`MPMKernels.wall_mu`, ...)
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


@dataclass(frozen=True)
class ReplaySlots:
    """Rows of recorded substeps, each what one substep's adjoint reads: ``particles`` (rows, N,
    SLOT_WIDTH) and ``nodes`` (rows, *grid_shape, SLOT_NODE_WIDTH), Taichi ndarrays. Kernels take
    them as arguments, so a substep records straight onto whichever rows the simulator hands it."""

    particles: object
    nodes: object


@ti.data_oriented
class MPMKernels:
    """Fields and kernels of one scene with ``n_particles`` particles (fixed at construction)."""

    @staticmethod
    def compiled_scene(scene: SceneConfig) -> dict:
        """The part of ``scene`` that the constructor below compiles in (keep the two in step): all
        of it but the tool's pose, the Coulomb frictions (fields, `set_friction`), the soil's sampling
        and the solver's run-time options, which the simulator sets at run time. The material stays
        whole: its functions may close over its values. `kernel_pool` reuses kernels across simulators
        by this."""
        data = scene.model_dump(mode="json")
        data["tool"] = {k: v for k, v in data["tool"].items() if k not in ("position", "rotvec", "friction")}
        data["container"] = {k: v for k, v in data["container"].items() if k not in FRICTION_FIELDS}
        data.pop("soil")
        data["solver"] = {k: data["solver"][k] for k in ("replay_window", "sleep")}
        return data

    def __init__(self, scene: SceneConfig, n_particles: int, dtype):
        """``scene.solver.replay_window``: the substeps a replay window holds (the warm-started SVD
        restarts at each window's first substep)."""
        self.scene = scene
        self.N = int(n_particles)
        self.dtype = dtype
        self.n_sub = scene.time.substeps
        self.dx = scene.grid.dx
        self.inv_dx = 1.0 / self.dx
        self.dt = scene.time.dt_sub
        self.size = tuple(float(s) for s in scene.container.size)
        self.grid_shape = tuple(int(np.ceil(s / self.dx - 1e-9)) + 2 * GRID_PAD + 1 for s in self.size)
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
        self.sleep = scene.solver.sleep  # compiled in: without it the substep has no sleeping code
        self.n_params = len(scene.material.parameter_names())

        f, N, n_sub = dtype, self.N, self.n_sub
        self.x = ti.Vector.field(3, f, needs_grad=True)  # position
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
        self.tool_p = ti.Vector.field(3, f, needs_grad=True)  # tool position at substeps 0..n_sub of a step
        self.tool_R = ti.Matrix.field(3, 3, f, needs_grad=True)  # tool rotation (columns: tool axes)
        self.p_start = ti.Vector.field(3, f, needs_grad=True)  # tool pose at the start of the substep ...
        self.R_start = ti.Matrix.field(3, 3, f, needs_grad=True)
        self.p_end = ti.Vector.field(3, f, needs_grad=True)  # ... and at its end
        self.R_end = ti.Matrix.field(3, 3, f, needs_grad=True)
        self.params = ti.field(f)  # material parameters, in `Material.parameter_names` order
        # Coulomb coefficients soil–tool, soil–wall (and lid), soil–floor: scalar fields, so that a new
        # value needs no compiling and the derived contact adjoints sum dL/dμ per thread (as the poses')
        self.tool_mu = ti.field(f, needs_grad=True)
        self.wall_mu = ti.field(f, needs_grad=True)
        self.floor_mu = ti.field(f, needs_grad=True)
        # ... and each particle's copy of them, which `material_kernel`'s derived adjoint reads: the
        # parameter gradients (the material's and `p2g_adjoint`'s density term) land in the particle's
        # own row (summed by `Simulator.backward`), not in one shared accumulator that every thread's
        # atomic adds would contend for (2.4× slower on two threads than on one)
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
        self.asleep = ti.field(ti.i32)  # 1: the particle sleeps through the current step (see `update_sleep`)
        self.calm = ti.field(ti.i32)  # step boundaries in a row at which it and its stencil were calm (≤ 2)
        self.node_hot = ti.field(ti.i32)  # 1: a particle faster than the rest speed scatters to this node
        self.sleep_mv = ti.Vector.field(3, f, needs_grad=True)  # the sleeping particles' (constant) share
        self.sleep_m = ti.field(f, needs_grad=True)  # of grid_mv and grid_m, scattered once per step
        self.n_awake = ti.field(ti.i32)
        self.max_speed2 = ti.field(f)
        self.min_dist = ti.field(f)

        fb = ti.FieldsBuilder()
        fb.dense(ti.ij, (2, N)).place(self.x, self.v, self.C, self.F, self.Jp)
        fb.dense(ti.i, N).place(self.U, self.V, self.sig, self.eps_new, self.stress)
        fb.dense(ti.i, N).place(self.v_pic, self.C_pic, self.v_tool)
        fb.dense(ti.ijk, self.grid_shape).place(self.grid_mv, self.grid_m, self.grid_v, self.grid_v_tool)
        fb.dense(ti.i, N).place(self.tool_near, self.near_ids)
        fb.dense(ti.ijk, self.grid_shape).place(self.node_near)
        fb.dense(ti.i, int(np.prod(self.grid_shape))).place(self.near_nodes)
        fb.dense(ti.i, 2).place(self.n_near)
        fb.dense(ti.ij, (self.n_slabs, N)).place(self.slab_ids)
        fb.dense(ti.i, self.n_slabs).place(self.slab_count)
        fb.dense(ti.i, 2).place(self.slab_loop)
        fb.dense(ti.i, n_sub + 1).place(self.tool_p, self.tool_R)
        fb.place(self.p_start, self.R_start, self.p_end, self.R_end)
        fb.place(self.tool_mu, self.wall_mu, self.floor_mu)
        fb.dense(ti.i, self.n_params).place(self.params)
        fb.dense(ti.i, N).place(self.particle_params)
        fb.place(self.p_vol, self.max_speed2, self.min_dist)
        fb.dense(ti.ijk, self.grid_shape).place(self.sleep_mv, self.sleep_m)
        fb.lazy_grad()
        fb.dense(ti.i, N).place(self.affine)
        fb.dense(ti.i, N).place(self.asleep, self.calm)
        fb.dense(ti.ijk, self.grid_shape).place(self.node_hot)
        fb.place(self.n_awake)
        self._tree = fb.finalize()
        self.slab_loop.from_numpy(np.array([self.slab_loop_length(c) for c in range(2)], dtype=np.int32))
        self.no_slots = ReplaySlots(  # for substeps that record nothing (row < 0): never written
            ti.ndarray(f, shape=(1, 1, SLOT_WIDTH)), ti.ndarray(f, shape=(1, 1, 1, 1, SLOT_NODE_WIDTH))
        )
        # the scene's material, compiled into the substep (the kernels never branch on material names)
        self.projection = scene.material.make_projection()
        self.principal_stress = scene.material.make_principal_stress()

    def destroy(self) -> None:
        self._tree.destroy()

    @property
    def float_bytes(self) -> int:
        return 8 if self.dtype == ti.f64 else 4

    @property
    def field_bytes(self) -> int:
        """Bytes held by these fields (values and gradients)."""
        per = self.float_bytes
        grad_particle = 2 * self.N * STATE_WIDTH + self.N * (9 + 9 + 3 + 3 + 3 + 3 + 9 + 3 + self.n_params)
        nodes = int(np.prod(self.grid_shape))
        grid = nodes * 14
        tool = (self.n_sub + 3) * 12 + 3  # poses, and the three friction coefficients
        lists = 4 * (4 * self.N + 5 * nodes + 5 + (self.N + 1) * self.n_slabs)  # int32 lists and flags
        return per * (2 * (grad_particle + grid + tool) + 9 * self.N) + lists

    def new_slots(self, rows: int) -> ReplaySlots:
        """Replay slots for ``rows`` substeps (zeroed)."""
        return ReplaySlots(
            ti.ndarray(self.dtype, shape=(rows, self.N, SLOT_WIDTH)),
            ti.ndarray(self.dtype, shape=(rows, *self.grid_shape, SLOT_NODE_WIDTH)),
        )

    def slot_bytes(self, rows: int) -> int:
        """Bytes of `new_slots` (``rows``)."""
        per = self.float_bytes
        return per * rows * (self.N * SLOT_WIDTH + int(np.prod(self.grid_shape)) * SLOT_NODE_WIDTH)

    # ------------------------------------------------------------------ helpers (ti.func)

    @ti.func
    def stencil(self, xp):
        """Lower corner ``base`` of the particle's 3×3×3 node block and its offset ``fx`` (cells) from it."""
        Xp = (xp - self.origin) * self.inv_dx
        base = ti.cast(ti.floor(Xp - 0.5), ti.i32)
        return base, Xp - base

    @ti.func
    def weights(self, fx):
        """Quadratic B-spline weights per axis for nodes base+0, +1, +2 (mpm88's three vectors)."""
        return [0.5 * (1.5 - fx) * (1.5 - fx), 0.75 - (fx - 1.0) * (fx - 1.0), 0.5 * (fx - 0.5) * (fx - 0.5)]

    @ti.func
    def dweights(self, fx):
        """Derivatives of `weights` with respect to fx (cells)."""
        return [fx - 1.5, -2.0 * (fx - 1.0), fx - 0.5]

    @ti.func
    def weight_and_gradient(
        self, w: ti.template(), dw: ti.template(), i: ti.template(), j: ti.template(), k: ti.template()
    ):
        """Weight of node base + (i, j, k) (compile-time offsets) and its gradient with respect to fx."""
        grad = ti.Vector(
            [dw[i][0] * w[j][1] * w[k][2], w[i][0] * dw[j][1] * w[k][2], w[i][0] * w[j][1] * dw[k][2]]
        )
        return w[i][0] * w[j][1] * w[k][2], grad

    @ti.func
    def tool_velocity(self, xw):
        """Velocity (m/s) over the substep of the tool's material point that ends at world point xw."""
        p0, R0, p1, R1 = self.p_start[None], self.R_start[None], self.p_end[None], self.R_end[None]
        return (R1 @ (R0.transpose() @ (xw - p0)) + p1 - xw) / self.dt

    @ti.func
    def tool_distance(self, xw, p, R):
        """Signed distance (m) of world point xw to the tool at p, R, and its gradient (world frame): the
        outward unit normal, shorter than 1 where the shovel's plates blend (see `ShovelGeometry`)."""
        d, g_local = self.sdf(R.transpose() @ (xw - p))
        return d, R @ g_local

    @ti.func
    def near_tool(self, xw, margin):
        """Cheap test against the tool's bounding box (grown by ``margin``) at the substep's end pose:
        only points inside it need the SDF, which keeps the contact code off most particles and nodes."""
        q = self.R_end[None].transpose() @ (xw - self.p_end[None]) - ti.Vector(self.tool_centre)
        return (ti.abs(q) - ti.Vector(self.tool_half)).max() < margin

    @ti.func
    def coulomb(self, v_rel, n, mu):
        """Remove the approaching normal component of v_rel; shrink the tangential one by μ|v_n|."""
        vn = v_rel.dot(n)
        vt = v_rel - vn * n
        vt_norm = ti.sqrt(vt.dot(vt) + 1e-20)
        scale = ti.max(0.0, 1.0 + mu * vn / vt_norm)
        return ti.select(vn < 0.0, scale * vt, v_rel)

    @ti.func
    def container_bc(self, xi, v):
        """Wall conditions at node position ``xi``; a node within ``wall_tol`` of a wall is on it
        (in float32, ``origin + I·dx`` lands a rounding error short of e.g. the 0.24 m wall)."""
        for a in ti.static(range(3)):
            on_lo = xi[a] <= self.wall_tol
            on_hi = xi[a] >= self.size[a] - self.wall_tol
            lo = on_lo and v[a] < 0.0
            hi = on_hi and v[a] > 0.0
            if ti.static(self.boundary == "sticky"):
                v = ti.select(on_lo or on_hi, ti.Vector.zero(self.dtype, 3), v)
            elif ti.static(self.boundary == "slip"):
                v[a] = ti.select(lo or hi, 0.0, v[a])
            else:
                mu = self.wall_mu[None]
                if ti.static(a == 2):  # the floor has its own coefficient (the lid keeps the walls')
                    mu = ti.select(on_lo, self.floor_mu[None], mu)
                vn = ti.abs(v[a])
                vt = v
                vt[a] = 0.0
                vt_norm = ti.sqrt(vt.dot(vt) + 1e-20)
                vt = vt * ti.max(0.0, 1.0 - mu * vn / vt_norm)
                v = ti.select(lo or hi, vt, v)
        return v

    # ------------------------------------------------------------------ per-particle and per-node physics

    @ti.func
    def trial_F(self, a, p):
        return (ti.Matrix.identity(self.dtype, 3) + self.dt * self.C[a, p]) @ self.F[a, p]

    @ti.func
    def store_svd(self, p, F_tmp, warm):
        """SVD of F_tmp into U, sig, V of particle p. ``warm``: the Jacobi iteration starts from V[p],
        the particle's right singular vectors of the previous substep (F changes little in a substep,
        so one sweep or none finishes it), else from the identity."""
        V0 = ti.select(warm, self.V[p], ti.Matrix.identity(self.dtype, 3))
        U, sig, V = self.svd(F_tmp, V0)
        self.U[p] = U
        self.V[p] = V
        self.sig[p] = sig

    @ti.func
    def svd_adjoint(self, p):
        """Adjoint of the SVD F_tmp = U Σ Vᵀ: (dL/dU, dL/dΣ, dL/dV) of particle p → dL/dF_tmp.

        The classic formula U[diag(ḡΣ) + (K∘A_U)Σ + Σ(K∘A_V)]Vᵀ with K_ij = 1/(σ_j² − σ_i²) is
        rearranged per off-diagonal entry into K_ij σ_j (A_U + A_V)_ij − (A_V)_ij / (σ_i + σ_j):
        the first numerator vanishes with σ_i − σ_j for the isotropic functions used here, and the
        second part has no singular denominator, so resting sand (σ_i ≈ σ_j) gets clean gradients.
        """
        U, V, s = self.U[p], self.V[p], self.sig[p]
        gU, gV, gs = self.U.grad[p], self.V.grad[p], self.sig.grad[p]
        A_U = U.transpose() @ gU - gU.transpose() @ U
        A_V = V.transpose() @ gV - gV.transpose() @ V
        M = ti.Matrix.zero(self.dtype, 3, 3)
        for i, j in ti.static(ti.ndrange(3, 3)):
            if ti.static(i == j):
                M[i, j] = gs[i]
            else:
                ds = s[j] * s[j] - s[i] * s[i]
                ds = ti.select(ds >= 0.0, ti.max(ds, self.svd_eps), ti.min(ds, -self.svd_eps))
                ss = s[i] + s[j]
                ss = ti.select(ss >= 0.0, ti.max(ss, 1e-6), ti.min(ss, -1e-6))
                M[i, j] = s[j] * (A_U[i, j] + A_V[i, j]) / ds - A_V[i, j] / ss
        return U @ M @ V.transpose()

    @ti.func
    def parameter_vector(self):
        """The material parameters (shared by all particles) as one vector."""
        return ti.Vector([self.params[i] for i in ti.static(range(self.n_params))])

    @ti.func
    def material_response(self, a, p, q):
        """The material's part of the stress update, on principal values: from the trial singular
        values in ``sig`` and the parameter vector ``q``, (elastic Hencky strain ε', plastic state
        Jp', principal Kirchhoff stress)."""
        E, nu = q[YOUNGS], q[POISSON]
        mu = E / (2.0 * (1.0 + nu))
        lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
        eps_new, jp_new = self.projection(self.sig[p], self.Jp[a, p], mu, lam, q)
        return eps_new, jp_new, self.principal_stress(eps_new, mu, lam, q)

    @ti.func
    def stress_scale(self):
        """−Δt V⁰ (4/Δx²): Kirchhoff stress → its share of the APIC matrix ``affine``."""
        return -self.dt * self.p_vol[None] * 4.0 * self.inv_dx * self.inv_dx

    @ti.func
    def affine_matrix(self, a, p, d):
        """−Δt V⁰ (4/Δx²) τ + m C with the Kirchhoff stress τ = U diag(d) Uᵀ."""
        U = self.U[p]
        D = ti.Matrix([[d[0], 0.0, 0.0], [0.0, d[1], 0.0], [0.0, 0.0, d[2]]])
        tau = U @ D @ U.transpose()
        p_mass = self.params[DENSITY] * self.p_vol[None]
        return self.stress_scale() * tau + p_mass * self.C[a, p]

    @ti.func
    def return_map_and_stress(self, a, p):
        """F' and Jp' into frame b from the SVD in U, sig, V; the APIC/stress matrix ``affine``.
        Returns the material's (ε', principal stress), which the replay keeps for the adjoint."""
        b = 1 - a
        eps_new, jp_new, d = self.material_response(a, p, self.parameter_vector())
        sig_new = ti.exp(eps_new)
        S_new = ti.Matrix([[sig_new[0], 0.0, 0.0], [0.0, sig_new[1], 0.0], [0.0, 0.0, sig_new[2]]])
        self.F[b, p] = self.U[p] @ S_new @ self.V[p].transpose()
        self.Jp[b, p] = jp_new
        self.affine[p] = self.affine_matrix(a, p, d)
        return eps_new, d

    @ti.func
    def scatter(self, a, p, grid_mv: ti.template(), grid_m: ti.template(), exclusive: ti.template()):
        """P2G of particle p into grid_mv, grid_m: momentum (with the stress and APIC terms of
        ``affine``) and mass. ``exclusive``: no other thread writes these nodes now (the slab
        loops), so plain adds; otherwise atomic ones."""
        p_mass = self.params[DENSITY] * self.p_vol[None]
        base, fx = self.stencil(self.x[a, p])
        w = self.weights(fx)
        mv = p_mass * self.v[a, p]
        A = self.affine[p]
        for offset in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
            dpos = (offset - fx) * self.dx
            weight = w[offset[0]][0] * w[offset[1]][1] * w[offset[2]][2]
            node = base + offset
            if ti.static(exclusive):
                grid_mv[node] = grid_mv[node] + weight * (mv + A @ dpos)
                grid_m[node] = grid_m[node] + weight * p_mass
            else:
                grid_mv[node] += weight * (mv + A @ dpos)
                grid_m[node] += weight * p_mass

    @ti.func
    def clear_slab_counts(self):
        """Unrolled, so that it joins a kernel's serial part: a parallel loop of a few stores would
        cost a launch on the thread pool (~40 µs on a CPU) for nothing."""
        for i in ti.static(range(self.n_slabs)):
            self.slab_count[i] = 0

    def slab_loop_length(self, colour: int) -> int:
        """Iterations of the loop over the slabs of one colour (``colour`` = 0: even slabs, 1: odd);
        `slab_at` maps them to slabs. The loops read it from `slab_loop` at run time: as a constant
        trip count it made LLVM spend 8 s more compiling the forward kernel of a tiny scene."""
        slabs = (self.n_slabs - colour + 1) // 2
        return -(-slabs // self.slab_threads) * self.slab_threads * self.slab_spread

    @ti.func
    def slab_at(self, i, colour: ti.template()):
        """The slab that iteration i of the colour's slab loop scatters, and how many of its particles
        it scatters: all of them at the slab's first iteration, none at the others. A slab owns
        ``slab_spread`` iterations, so that Taichi's CPU threads, each given one contiguous block of
        iterations, take a slab each in turn: thread t gets slabs t, t + T, t + 2T, ... of the
        colour (T threads), and the soil, which fills some of the container's length only, is
        shared among them. On a GPU, one iteration per slab."""
        T = ti.static(self.slab_threads)
        per_thread = ti.static(self.slab_loop_length(colour) // (self.slab_spread * T))
        k = i // self.slab_spread
        j = (k % per_thread) * T + k // per_thread
        slab = ti.min(2 * j + colour, self.n_slabs - 1)
        first = i % self.slab_spread == 0 and 2 * j + colour < self.n_slabs
        return slab, ti.select(first, self.slab_count[slab], 0)

    @ti.func
    def list_by_slab(self, a, p):
        """List particle p under the x-slab of its stencil's base node (`slab_count` zeroed first)."""
        base, _ = self.stencil(self.x[a, p])
        i = ti.min(ti.max(base[0] // SLAB_CELLS, 0), self.n_slabs - 1)
        self.slab_ids[i, ti.atomic_add(self.slab_count[i], 1)] = p

    @ti.func
    def free_velocity(self, I):
        """Velocity of node I from its momentum, after gravity (before any contact)."""
        v = self.grid_mv[I] / ti.max(self.grid_m[I], MASS_EPS)
        v[2] -= self.dt * self.gravity
        return v

    @ti.func
    def node_contact(self, xi, v):
        """Node velocity after tool contact: full within the skin, fading linearly to none over the band
        beyond it, so that the grid velocity stays continuous in the tool pose (no jumps under finite
        differences)."""
        d, g = self.tool_distance(xi, self.p_end[None], self.R_end[None])
        n = g / ti.sqrt(g.dot(g) + NORMAL_EPS)
        vc = self.tool_velocity(xi)
        contact = ti.min(ti.max((self.skin + self.band - d) / self.band, 0.0), 1.0)
        return v + contact * (vc + self.coulomb(v - vc, n, self.tool_mu[None]) - v)

    @ti.func
    def node_near_tool(self, xi):
        return self.near_tool(xi, self.skin + self.band)

    @ti.func
    def node_output(self, I, xi, v):
        """Container walls. A node lighter than MASS_EPS keeps its (vanishing) momentum / MASS_EPS rather
        than being zeroed: zeroing would make the velocity jump as a node's mass crosses the threshold."""
        self.grid_v[I] = self.container_bc(xi, v)

    @ti.func
    def gather(self, a, p):
        base, fx = self.stencil(self.x[a, p])
        w = self.weights(fx)
        new_v = ti.Vector.zero(self.dtype, 3)
        new_C = ti.Matrix.zero(self.dtype, 3, 3)
        for offset in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
            dpos = (offset - fx) * self.dx
            weight = w[offset[0]][0] * w[offset[1]][1] * w[offset[2]][2]
            g_v = self.grid_v[base + offset]
            new_v += weight * g_v
            new_C += 4.0 * self.inv_dx * self.inv_dx * weight * g_v.outer_product(dpos)
        return new_v, new_C

    @ti.func
    def particle_near_tool(self, xp, new_v):
        return self.near_tool(xp + self.dt * new_v, self.dx)

    @ti.func
    def particle_contact(self, xp, new_v):
        """Particle velocity after the tool: Coulomb friction ramping in over the first
        PENETRATION_RAMP cells of penetration (continuity), then a push out of the solid."""
        x_pred = xp + self.dt * new_v
        d, g = self.tool_distance(x_pred, self.p_end[None], self.R_end[None])
        n = g / ti.sqrt(g.dot(g) + NORMAL_EPS)
        vc = self.tool_velocity(x_pred)
        contact = ti.min(ti.max(-d / (PENETRATION_RAMP * self.dx), 0.0), 1.0)
        new_v += contact * (vc + self.coulomb(new_v - vc, n, self.tool_mu[None]) - new_v)
        d2, g2 = self.tool_distance(xp + self.dt * new_v, self.p_end[None], self.R_end[None])
        # a Newton step onto the surface (exact on faces, first-order where the plates blend)
        return new_v + ti.select(d2 < 0.0, -d2 / self.dt, 0.0) * g2 / (g2.dot(g2) + NORMAL_EPS)

    @ti.func
    def advect(self, a, p, new_v, new_C):
        """Container clamp, then move particle p into frame b."""
        b = 1 - a
        x_new = self.x[a, p] + self.dt * new_v
        for k in ti.static(range(3)):
            outside = x_new[k] < 0.0 or x_new[k] > self.size[k]
            new_v[k] = ti.select(outside, 0.0, new_v[k])
            x_new[k] = ti.min(ti.max(x_new[k], 0.0), self.size[k])
        self.x[b, p] = x_new
        self.v[b, p] = new_v
        self.C[b, p] = new_C

    # ------------------------------------------------------------------ the forward substep

    @ti.func
    def set_pose(self, s):
        self.p_start[None] = self.tool_p[s]
        self.R_start[None] = self.tool_R[s]
        self.p_end[None] = self.tool_p[s + 1]
        self.R_end[None] = self.tool_R[s + 1]

    @ti.kernel
    def substep_kernel(
        self, a: ti.i32, s: ti.i32, row: ti.i32, particles: ti.types.ndarray(), nodes: ti.types.ndarray()
    ):
        """One substep frame a → b at tool poses s → s+1, fused into one launch (Taichi's per-launch
        cost from Python is ~0.1 ms). With ``row >= 0`` what its adjoint reads is recorded in that row
        of the replay slots ``particles``, ``nodes`` (`ReplaySlots`)."""
        self.set_pose(s)
        self.clear_slab_counts()
        for I in ti.grouped(self.grid_m):
            if ti.static(self.sleep):  # the sleeping particles' share, scattered once per step
                self.grid_mv[I] = self.sleep_mv[I]
                self.grid_m[I] = self.sleep_m[I]
            else:
                self.grid_mv[I] = ti.Vector.zero(self.dtype, 3)
                self.grid_m[I] = 0.0
        for p in range(self.N):
            if ti.static(self.sleep):
                if self.asleep[p]:
                    self.sleeping_particle(a, p, row, particles)
                else:
                    self.stress_update(a, p, s, row, particles)
                    self.list_by_slab(a, p)
            else:
                self.stress_update(a, p, s, row, particles)
                self.list_by_slab(a, p)
        # P2G without atomics (a CPU's atomic float add costs more than the rest of the stencil):
        # slabs in parallel (`slab_at` deals them to the threads), every other slab at a time (their
        # stencils are disjoint), each slab's particles in order
        for colour in ti.static(range(2)):
            for i in range(self.slab_loop[colour]):
                slab, count = self.slab_at(i, colour)
                for q in range(count):
                    self.scatter(a, self.slab_ids[slab, q], self.grid_mv, self.grid_m, True)
        for I in ti.grouped(self.grid_m):
            v = self.free_velocity(I)
            xi = self.origin + I * self.dx
            if self.node_near_tool(xi):
                v = self.node_contact(xi, v)
            self.node_output(I, xi, v)
            if row >= 0:
                self.record_node(I, row, nodes)
        for p in range(self.N):
            if ti.static(self.sleep):
                if not self.asleep[p]:
                    self.g2p(a, p, row, particles)
            else:
                self.g2p(a, p, row, particles)

    @ti.func
    def stress_update(self, a, p, s, row, particles: ti.template()):
        """Trial F, its SVD, the return map and stress of particle p at substep s (recorded in ``row``
        of the replay slots if ≥ 0). The SVD is warm-started except at a replay window's first substep: a
        window's replay then starts from the state alone, as the forward did, and repeats it exactly."""
        self.store_svd(p, self.trial_F(a, p), s % self.window != 0)
        eps_new, d = self.return_map_and_stress(a, p)
        if row >= 0:
            self.record_particle(a, p, row, particles, eps_new, d)

    @ti.func
    def sleeping_particle(self, a, p, row, particles: ti.template()):
        """A sleeping particle stays as it is; its SVD, ε', τ and affine are `refresh_sleep`'s."""
        self.copy_particle(a, 1 - a, p)
        if row >= 0:
            self.record_particle(a, p, row, particles, self.eps_new[p], self.stress[p])

    @ti.func
    def record_particle(self, a, p, row, particles: ti.template(), eps_new, d):
        """Particle p's input state (frame a), SVD, ε' and principal stress into ``row`` of the slots."""
        self.pack(a, p, particles, row)
        for i, j in ti.static(ti.ndrange(3, 3)):
            particles[row, p, SLOT_U + 3 * i + j] = self.U[p][i, j]
            particles[row, p, SLOT_V + 3 * i + j] = self.V[p][i, j]
        for i in ti.static(range(3)):
            particles[row, p, SLOT_SIG + i] = self.sig[p][i]
            particles[row, p, SLOT_EPS + i] = eps_new[i]
            particles[row, p, SLOT_STRESS + i] = d[i]

    @ti.func
    def restore_particle(self, a, p, row, particles: ti.template()):
        """The inverse of `record_particle`, and of `g2p`'s record of the gathered velocity: particle
        p's frame a, SVD, ε', principal stress and v_pic from ``row`` of the slots."""
        self.unpack(a, p, particles, row)
        for i, j in ti.static(ti.ndrange(3, 3)):
            self.U[p][i, j] = particles[row, p, SLOT_U + 3 * i + j]
            self.V[p][i, j] = particles[row, p, SLOT_V + 3 * i + j]
        for i in ti.static(range(3)):
            self.sig[p][i] = particles[row, p, SLOT_SIG + i]
            self.eps_new[p][i] = particles[row, p, SLOT_EPS + i]
            self.stress[p][i] = particles[row, p, SLOT_STRESS + i]
            self.v_pic[p][i] = particles[row, p, SLOT_VPIC + i]

    @ti.func
    def record_node(self, I, row, nodes: ti.template()):
        """Grid node I's momentum, mass and velocity into ``row`` of the slots."""
        for k in ti.static(range(3)):
            nodes[row, I[0], I[1], I[2], SLOT_MV + k] = self.grid_mv[I][k]
            nodes[row, I[0], I[1], I[2], SLOT_GRID_V + k] = self.grid_v[I][k]
        nodes[row, I[0], I[1], I[2], SLOT_M] = self.grid_m[I]

    @ti.func
    def restore_node(self, I, row, nodes: ti.template()):
        """The inverse of `record_node`."""
        for k in ti.static(range(3)):
            self.grid_mv[I][k] = nodes[row, I[0], I[1], I[2], SLOT_MV + k]
            self.grid_v[I][k] = nodes[row, I[0], I[1], I[2], SLOT_GRID_V + k]
        self.grid_m[I] = nodes[row, I[0], I[1], I[2], SLOT_M]

    @ti.func
    def g2p(self, a, p, row, particles: ti.template()):
        """G2P, tool projection and advection of particle p (its gathered velocity recorded in ``row``
        of the slots if ≥ 0)."""
        new_v, new_C = self.gather(a, p)
        if row >= 0:
            for i in ti.static(range(3)):
                particles[row, p, SLOT_VPIC + i] = new_v[i]
        xp = self.x[a, p]
        if self.particle_near_tool(xp, new_v):
            new_v = self.particle_contact(xp, new_v)
        self.advect(a, p, new_v, new_C)

    def substep(self, a: int, s: int, slots: ReplaySlots | None = None, row: int = -1) -> None:
        """One substep from frame a to frame b; recorded for `substep_grad` in ``row`` of ``slots``
        if given."""
        if slots is None:
            slots, row = self.no_slots, -1
        self.substep_kernel(a, s, row, slots.particles, slots.nodes)

    # ------------------------------------------------------------------ the substep's adjoint

    @ti.kernel
    def adjoint_inputs(
        self, a: ti.i32, s: ti.i32, row: ti.i32, particles: ti.types.ndarray(), nodes: ti.types.ndarray()
    ):
        """Everything the substep's adjoint kernels read, restored or recomputed in one launch, and
        the adjoint of the last stage (container clamp and advection), which is plain enough to
        write here.

        Restores frame a, the SVD, the material's strain and stress, the gathered velocity and the
        grid from ``row`` of the replay slots; recomputes the tool lists and their contact velocities;
        zeroes the accumulated temporaries; leaves dL/d(v after contact) and dL/dC_pic from
        dL/d(frame b).
        """
        self.set_pose(s)
        self.n_near[0] = 0
        self.n_near[1] = 0
        self.p_start.grad[None] = ti.Vector.zero(self.dtype, 3)
        self.R_start.grad[None] = ti.Matrix.zero(self.dtype, 3, 3)
        self.p_end.grad[None] = ti.Vector.zero(self.dtype, 3)
        self.R_end.grad[None] = ti.Matrix.zero(self.dtype, 3, 3)
        self.clear_slab_counts()
        for p in range(self.N):
            self.restore_particle(a, p, row, particles)
            self.sig.grad[p] = ti.Vector.zero(self.dtype, 3)
            if ti.static(self.sleep):
                if self.asleep[p]:
                    self.sleeping_particle_adjoint(a, p)
                else:
                    self.awake_particle_inputs(a, p)
            else:
                self.awake_particle_inputs(a, p)
        for I in ti.grouped(self.grid_m):
            self.restore_node(I, row, nodes)
            self.grid_mv.grad[I] = ti.Vector.zero(self.dtype, 3)
            self.grid_m.grad[I] = 0.0
            self.grid_v.grad[I] = ti.Vector.zero(self.dtype, 3)
            self.grid_v_tool.grad[I] = ti.Vector.zero(self.dtype, 3)
            xi = self.origin + I * self.dx
            near = self.node_near_tool(xi)
            self.node_near[I] = ti.cast(near, ti.i32)
            if near:
                self.near_nodes[ti.atomic_add(self.n_near[1], 1)] = I
                self.grid_v_tool[I] = self.node_contact(xi, self.free_velocity(I))

    @ti.func
    def awake_particle_inputs(self, a, p):
        """`adjoint_inputs` for a particle that moved: its tool-list entry, contact velocity, slab and
        the adjoint of its advection."""
        self.zero_frame_grad(a, p)
        near = self.particle_near_tool(self.x[a, p], self.v_pic[p])
        self.tool_near[p] = ti.cast(near, ti.i32)
        new_v = self.v_pic[p]
        if near:
            self.near_ids[ti.atomic_add(self.n_near[0], 1)] = p
            new_v = self.particle_contact(self.x[a, p], new_v)
            self.v_tool[p] = new_v
        self.list_by_slab(a, p)
        self.advect_adjoint(a, p, new_v)

    @ti.func
    def sleeping_particle_adjoint(self, a, p):
        """Adjoint of `sleeping_particle`'s copy: frame a's gradients are frame b's. What its frozen
        share of the grid contributed is collected over the step (``sleep_mv.grad``, ``sleep_m.grad``)
        and reversed once, at the step's start (`refresh_sleep_grad`)."""
        self.copy_particle_grad(1 - a, a, p)

    @ti.func
    def advect_adjoint(self, a, p, new_v):
        """Adjoint of `advect` for particle p moved with ``new_v``: dL/d(frame b) → dL/dx (frame a),
        dL/d(velocity after contact) (into v_tool.grad or v_pic.grad) and dL/dC_pic."""
        b = 1 - a
        x_new = self.x[a, p] + self.dt * new_v
        g_x, g_v = self.x.grad[b, p], self.v.grad[b, p]
        g_new_v = ti.Vector.zero(self.dtype, 3)
        g_xa = ti.Vector.zero(self.dtype, 3)
        for k in ti.static(range(3)):
            inside = x_new[k] >= 0.0 and x_new[k] <= self.size[k]  # clamped components: no gradient
            g_new_v[k] = ti.select(inside, g_v[k] + self.dt * g_x[k], 0.0)
            g_xa[k] = ti.select(inside, g_x[k], 0.0)
        self.x.grad[a, p] += g_xa
        self.C_pic.grad[p] = self.C.grad[b, p]
        near = self.tool_near[p] == 1
        self.v_tool.grad[p] = ti.select(near, g_new_v, ti.Vector.zero(self.dtype, 3))
        self.v_pic.grad[p] = ti.select(near, ti.Vector.zero(self.dtype, 3), g_new_v)

    @ti.func
    def contact_listed_node(self, i):
        I = self.near_nodes[i]
        self.grid_v_tool[I] = self.node_contact(self.origin + I * self.dx, self.free_velocity(I))

    @ti.func
    def contact_listed_particle(self, a, i):
        p = self.near_ids[i]
        self.v_tool[p] = self.particle_contact(self.x[a, p], self.v_pic[p])

    @ti.kernel
    def tool_contact_particles(self, a: ti.i32):
        """Contact velocities of the listed particles (differentiated by Taichi)."""
        for i in range(self.n_near[0]):
            self.contact_listed_particle(a, i)

    @ti.kernel
    def g2p_gather_adjoint(self, a: ti.i32):
        """Hand-written adjoint of the gather (Taichi 1.7 mis-differentiates stencils in non-unrolled
        loops, and differentiating the unrolled ones takes minutes to compile). The x-derivative of
        dpos in C_pic sums to −(4/Δx²) gCᵀ v_pic (Σᵢ wᵢ vᵢ = v_pic), so it is taken once, not per node.

        Its scatter into grid_v.grad runs without atomics (an atomic float add costs more than the
        rest of the stencil on a CPU): the particles are listed by the x-slab of their stencil
        (`adjoint_inputs`), slabs in parallel, every other slab at a time — their stencils are
        disjoint — and each slab's particles in order."""
        for colour in ti.static(range(2)):
            for i in range(self.slab_loop[colour]):
                slab, count = self.slab_at(i, colour)
                for q in range(count):
                    self.gather_adjoint_particle(a, self.slab_ids[slab, q])

    @ti.func
    def times_offset(self, x, k: ti.template()):
        """x · k for a compile-time stencil offset entry k ∈ {1, 2} (0 is skipped by the callers):
        an addition, not a product."""
        return x if ti.static(k == 1) else 2.0 * x

    @ti.func
    def at_offset(self, c, M, offset: ti.template()):
        """c + M @ offset at a compile-time stencil offset (entries 0, 1, 2), by additions only: the
        adjoints' stencils evaluate affine functions of dpos = (offset − fx) Δx this way, with the
        fx part folded into c once per particle instead of a matrix product per node."""
        r = c
        for d in ti.static(range(3)):
            if ti.static(offset[d] > 0):
                r += self.times_offset(ti.Vector([M[0, d], M[1, d], M[2, d]]), offset[d])
        return r

    @ti.func
    def gather_adjoint_particle(self, a, p):
        base, fx = self.stencil(self.x[a, p])
        w, dw = self.weights(fx), self.dweights(fx)
        gv_pic, gC_pic = self.v_pic.grad[p], self.C_pic.grad[p]
        k = 4.0 * self.inv_dx * self.inv_dx
        kG = k * self.dx * gC_pic  # dL/d(node velocity) = gv_pic + kG (offset − fx)
        g0 = gv_pic - kG @ fx
        g_w = ti.Vector.zero(self.dtype, 3)  # dL/dfx through the weights
        for offset in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
            weight, dweight = self.weight_and_gradient(w, dw, offset[0], offset[1], offset[2])
            node = base + offset
            g_node = self.at_offset(g0, kG, offset)
            self.grid_v.grad[node] = self.grid_v.grad[node] + weight * g_node  # no other thread's node
            g_w += dweight * self.grid_v[node].dot(g_node)
        self.x.grad[a, p] += self.inv_dx * g_w - k * (gC_pic.transpose() @ self.v_pic[p])

    @ti.kernel
    def grid_velocity(self):
        """The grid update (differentiated by Taichi, both loops in one launch): the contact velocities
        of the listed nodes first, then every loaded node's velocity with them. Empty nodes are left
        alone: no particle reads them, so their adjoint is zero (most of the grid is empty, and Taichi's
        derived adjoint would otherwise pay for every node)."""
        for i in range(self.n_near[1]):
            self.contact_listed_node(i)
        for I in ti.grouped(self.grid_m):
            if self.grid_m[I] > 0.0:
                v = self.free_velocity(I)
                if self.node_near[I]:
                    v = self.grid_v_tool[I]
                self.node_output(I, self.origin + I * self.dx, v)

    @ti.kernel
    def p2g_adjoint(self, a: ti.i32):
        """Hand-written adjoints of `scatter` (see `g2p_gather_adjoint`) and of the stress update's
        assembly from the material's principal values — F' = U exp(ε') Vᵀ, τ = U diag(τᵢ) Uᵀ,
        affine = −Δt V⁰ (4/Δx²) τ + m C — leaving dL/dε' and dL/dτᵢ for the material's derived
        adjoint (`material_kernel`) and dL/dU, dL/dV for the SVD's. With sleeping particles, the grid's
        gradient is also summed into their share's (`sleeping_particle_adjoint`)."""
        for p in range(self.N):
            if ti.static(self.sleep):
                if not self.asleep[p]:
                    self.p2g_adjoint_particle(a, p, self.grid_mv, self.grid_m, True)
            else:
                self.p2g_adjoint_particle(a, p, self.grid_mv, self.grid_m, True)
        if ti.static(self.sleep):
            for I in ti.grouped(self.grid_m):
                self.sleep_mv.grad[I] += self.grid_mv.grad[I]
                self.sleep_m.grad[I] += self.grid_m.grad[I]

    @ti.func
    def p2g_adjoint_particle(self, a, p, grid_mv: ti.template(), grid_m: ti.template(), moved: ti.template()):
        """`p2g_adjoint` of particle p, from the gradients of the grid share it was scattered into
        (``grid_mv``, ``grid_m``). ``moved``: its F' = U exp(ε') Vᵀ went into frame b (False for a
        sleeping particle, whose F stays as it is)."""
        b = 1 - a
        p_vol = self.p_vol[None]
        p_mass = self.params[DENSITY] * p_vol
        d = self.stress[p]
        xp, vp, A = self.x[a, p], self.v[a, p], self.affine_matrix(a, p, d)
        base, fx = self.stencil(xp)
        w, dw = self.weights(fx), self.dweights(fx)
        g_w = ti.Vector.zero(self.dtype, 3)  # dL/dfx through the weights
        g_mv_sum = ti.Vector.zero(self.dtype, 3)  # Σᵢ wᵢ dL/d(mv)ᵢ
        g_m_sum = 0.0  # Σᵢ wᵢ dL/dmᵢ
        A_dx = A * self.dx  # the node's momentum p_mass vp + A dpos = mv0 + A_dx offset
        mv0 = p_mass * vp - A_dx @ fx
        g_A_offset = ti.Matrix.zero(self.dtype, 3, 3)  # Σᵢ wᵢ dL/d(mv)ᵢ ⊗ offsetᵢ
        for offset in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
            weight, dweight = self.weight_and_gradient(w, dw, offset[0], offset[1], offset[2])
            g_mv = grid_mv.grad[base + offset]
            g_m = grid_m.grad[base + offset]
            g_w += dweight * (self.at_offset(mv0, A_dx, offset).dot(g_mv) + p_mass * g_m)
            w_g_mv = weight * g_mv
            g_mv_sum += w_g_mv
            g_m_sum += weight * g_m
            for d in ti.static(range(3)):
                if ti.static(offset[d] > 0):
                    for r in ti.static(range(3)):
                        g_A_offset[r, d] += self.times_offset(w_g_mv[r], offset[d])
        g_A = self.dx * (g_A_offset - g_mv_sum.outer_product(fx))  # Σᵢ wᵢ dL/d(mv)ᵢ ⊗ dposᵢ
        # dpos = (offset − fx) Δx moves with x: −Aᵀ Σᵢ wᵢ dL/d(mv)ᵢ
        self.x.grad[a, p] += self.inv_dx * g_w - A.transpose() @ g_mv_sum
        self.v.grad[a, p] += p_mass * g_mv_sum
        g_mass = vp.dot(g_mv_sum) + g_m_sum
        # the stress update's assembly, from dL/daffine = g_A and dL/dF' (frame b)
        U, V, sig_new, C = self.U[p], self.V[p], ti.exp(self.eps_new[p]), self.C[a, p]
        S_new = ti.Matrix([[sig_new[0], 0.0, 0.0], [0.0, sig_new[1], 0.0], [0.0, 0.0, sig_new[2]]])
        D = ti.Matrix([[d[0], 0.0, 0.0], [0.0, d[1], 0.0], [0.0, 0.0, d[2]]])
        g_tau = self.stress_scale() * g_A
        UgU = U.transpose() @ g_tau @ U
        self.stress.grad[p] = ti.Vector([UgU[i, i] for i in ti.static(range(3))])
        if ti.static(moved):
            g_F = self.F.grad[b, p]
            UgV = U.transpose() @ g_F @ V
            self.eps_new.grad[p] = ti.Vector([UgV[i, i] * sig_new[i] for i in ti.static(range(3))])
            self.U.grad[p] = g_F @ V @ S_new + (g_tau + g_tau.transpose()) @ U @ D
            self.V.grad[p] = g_F.transpose() @ U @ S_new
        else:
            self.eps_new.grad[p] = ti.Vector.zero(self.dtype, 3)
            self.U.grad[p] = (g_tau + g_tau.transpose()) @ U @ D
            self.V.grad[p] = ti.Matrix.zero(self.dtype, 3, 3)
        self.C.grad[a, p] += p_mass * g_A
        g_mass += (g_A * C).sum()
        self.particle_params.grad[p][DENSITY] += g_mass * p_vol  # (per particle: see its field)

    @ti.kernel
    def material_kernel(self, a: ti.i32, sleeping: ti.template()):
        """The material's return map and principal stress (differentiated by Taichi: the material's
        functions are the user's, so their adjoint is derived): sig, Jp, parameters → ε', Jp', τᵢ, with
        the parameters read from the particle's own copy (`particle_params`). ``sleeping``: for the
        sleeping particles at their step's start (`refresh_sleep`, which keeps their Jp), else for the
        others."""
        for p in range(self.N):
            if ti.static(self.sleep):
                if self.asleep[p] == ti.static(int(sleeping)):
                    self.material_particle(a, p, sleeping)
            else:
                self.material_particle(a, p, sleeping)

    @ti.func
    def material_particle(self, a, p, sleeping: ti.template()):
        eps_new, jp_new, d = self.material_response(a, p, self.particle_params[p])
        if ti.static(not sleeping):
            self.Jp[1 - a, p] = jp_new
        self.eps_new[p] = eps_new
        self.stress[p] = d

    @ti.kernel
    def trial_F_adjoint(self, a: ti.i32, s: ti.i32):
        """Hand-written adjoints of the SVD and of F_tmp = (I + Δt C) F, and the tool poses' share."""
        self.tool_p.grad[s] += self.p_start.grad[None]
        self.tool_R.grad[s] += self.R_start.grad[None]
        self.tool_p.grad[s + 1] += self.p_end.grad[None]
        self.tool_R.grad[s + 1] += self.R_end.grad[None]
        for p in range(self.N):
            if ti.static(self.sleep):
                if not self.asleep[p]:
                    self.trial_F_adjoint_particle(a, p)
            else:
                self.trial_F_adjoint_particle(a, p)

    @ti.func
    def trial_F_adjoint_particle(self, a, p):
        g_F_tmp = self.svd_adjoint(p)
        self.C.grad[a, p] += self.dt * g_F_tmp @ self.F[a, p].transpose()
        self.F.grad[a, p] += (
            ti.Matrix.identity(self.dtype, 3) + self.dt * self.C[a, p]
        ).transpose() @ g_F_tmp

    def substep_grad(self, a: int, s: int, slots: ReplaySlots, row: int) -> None:
        """Adjoint of substep s recorded in ``row`` of ``slots``: dL/d(frame b) → dL/d(frame a), the
        material and the tool poses s, s+1 (accumulated)."""
        self.adjoint_inputs(a, s, row, slots.particles, slots.nodes)
        self.tool_contact_particles.grad(a)
        self.g2p_gather_adjoint(a)
        self.grid_velocity.grad()
        self.p2g_adjoint(a)
        self.material_kernel.grad(a, False)
        self.trial_F_adjoint(a, s)

    @ti.kernel
    def sleeping_share_adjoint(self):
        """Adjoint of `refresh_sleep`'s scatter: the sleeping particles' frame-0 state from the gradient of
        their share of the grid, summed over the step's substeps."""
        for p in range(self.N):
            if self.asleep[p]:
                self.p2g_adjoint_particle(0, p, self.sleep_mv, self.sleep_m, False)

    @ti.kernel
    def sleeping_svd_adjoint(self):
        for p in range(self.N):
            if self.asleep[p]:
                self.trial_F_adjoint_particle(0, p)

    def refresh_sleep_grad(self) -> None:
        """Adjoint of `refresh_sleep` (scatter, material, SVD of the sleeping particles), after the
        adjoint of a step's first substep, from the step's ``sleep_mv.grad`` and ``sleep_m.grad``."""
        self.sleeping_share_adjoint()
        self.material_kernel.grad(0, True)
        self.sleeping_svd_adjoint()

    # ------------------------------------------------------------------ sleeping particles

    @ti.kernel
    def update_sleep(self, reach: float, rest_speed: float):
        """Which particles sleep through the step that starts now (frame 0, tool pose 0).

        A particle is calm when it is slower than ``rest_speed`` (m/s), farther than ``reach`` (m)
        from the tool, and no particle faster than ``rest_speed`` shares a node of its stencil; it
        sleeps once it has been calm at two step boundaries in a row, i.e. stayed calm through a
        whole simulated step (sampled soil at v = 0 is not calm after its first step: it falls).
        A sleeping particle wakes as soon as it is not calm."""
        for I in ti.grouped(self.node_hot):
            self.node_hot[I] = 0
        for p in range(self.N):
            v = self.v[0, p]
            if v.dot(v) >= rest_speed * rest_speed:
                base, _ = self.stencil(self.x[0, p])
                for offset in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
                    self.node_hot[base + offset] = 1
        self.n_awake[None] = 0
        for p in range(self.N):
            v = self.v[0, p]
            d, _ = self.tool_distance(self.x[0, p], self.tool_p[0], self.tool_R[0])
            base, _ = self.stencil(self.x[0, p])
            hot = 0
            for offset in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
                hot = ti.max(hot, self.node_hot[base + offset])
            calm = v.dot(v) < rest_speed * rest_speed and d > reach and hot == 0
            count = ti.select(calm, ti.min(self.calm[p] + 1, 2), 0)
            self.calm[p] = count
            self.asleep[p] = ti.cast(count >= 2, ti.i32)
            self.n_awake[None] += 1 - self.asleep[p]

    @ti.kernel
    def refresh_sleep(self):
        """The sleeping particles' SVD, stress, APIC matrix and share of the grid, from their frozen
        state in frame 0: constant through the step, so computed once instead of every substep."""
        for I in ti.grouped(self.sleep_m):
            self.sleep_mv[I] = ti.Vector.zero(self.dtype, 3)
            self.sleep_m[I] = 0.0
        for p in range(self.N):
            if self.asleep[p]:
                self.store_svd(p, self.trial_F(0, p), False)
                eps_new, d = self.return_map_and_stress(0, p)  # (its F', Jp' in frame 1 are overwritten)
                self.eps_new[p] = eps_new
                self.stress[p] = d
        for p in range(self.N):
            if self.asleep[p]:
                self.scatter(0, p, self.sleep_mv, self.sleep_m, False)

    # ------------------------------------------------------------------ state movement

    @ti.func
    def pack(self, a, p, out: ti.template(), i):
        for k in ti.static(range(3)):
            out[i, p, k] = self.x[a, p][k]
            out[i, p, 3 + k] = self.v[a, p][k]
        for k, l in ti.static(ti.ndrange(3, 3)):
            out[i, p, 6 + 3 * k + l] = self.C[a, p][k, l]
            out[i, p, 15 + 3 * k + l] = self.F[a, p][k, l]
        out[i, p, 24] = self.Jp[a, p]

    @ti.func
    def unpack(self, a, p, src: ti.template(), i):
        for k in ti.static(range(3)):
            self.x[a, p][k] = src[i, p, k]
            self.v[a, p][k] = src[i, p, 3 + k]
        for k, l in ti.static(ti.ndrange(3, 3)):
            self.C[a, p][k, l] = src[i, p, 6 + 3 * k + l]
            self.F[a, p][k, l] = src[i, p, 15 + 3 * k + l]
        self.Jp[a, p] = src[i, p, 24]

    @ti.kernel
    def save_checkpoint(self, a: ti.i32, store: ti.types.ndarray(), i: ti.i32):
        for p in range(self.N):
            self.pack(a, p, store, i)

    @ti.kernel
    def load_checkpoint(self, a: ti.i32, store: ti.types.ndarray(), i: ti.i32):
        for p in range(self.N):
            self.unpack(a, p, store, i)

    @ti.func
    def zero_frame_grad(self, a, p):
        self.x.grad[a, p] = ti.Vector.zero(self.dtype, 3)
        self.v.grad[a, p] = ti.Vector.zero(self.dtype, 3)
        self.C.grad[a, p] = ti.Matrix.zero(self.dtype, 3, 3)
        self.F.grad[a, p] = ti.Matrix.zero(self.dtype, 3, 3)
        self.Jp.grad[a, p] = 0.0

    @ti.kernel
    def copy_frame(self, src: ti.i32, dst: ti.i32):
        for p in range(self.N):
            self.copy_particle(src, dst, p)

    @ti.func
    def copy_particle(self, src, dst, p):
        self.x[dst, p] = self.x[src, p]
        self.v[dst, p] = self.v[src, p]
        self.C[dst, p] = self.C[src, p]
        self.F[dst, p] = self.F[src, p]
        self.Jp[dst, p] = self.Jp[src, p]

    @ti.kernel
    def move_grad(self, src: ti.i32, dst: ti.i32):
        """Adjoint of `copy_frame(dst, src)`: gradients move from frame src to frame dst; src's are zeroed."""
        for p in range(self.N):
            self.copy_particle_grad(src, dst, p)
            self.zero_frame_grad(src, p)

    @ti.func
    def copy_particle_grad(self, src, dst, p):
        """Adjoint of `copy_particle` (src → dst) into an unset frame: dst's gradients are src's."""
        self.x.grad[dst, p] = self.x.grad[src, p]
        self.v.grad[dst, p] = self.v.grad[src, p]
        self.C.grad[dst, p] = self.C.grad[src, p]
        self.F.grad[dst, p] = self.F.grad[src, p]
        self.Jp.grad[dst, p] = self.Jp.grad[src, p]

    @ti.kernel
    def copy_params_to_particles(self):
        """Each particle's copy of the material parameters (`particle_params`), after they change."""
        for p in range(self.N):
            self.particle_params[p] = self.parameter_vector()

    @ti.kernel
    def probe(self, a: ti.i32):
        """Largest squared particle speed and smallest particle–tool distance (tool pose 0 of the step)."""
        self.max_speed2[None] = 0.0
        self.min_dist[None] = ti.math.inf
        for p in range(self.N):
            v = self.v[a, p]
            ti.atomic_max(self.max_speed2[None], v.dot(v))
            d, _ = self.tool_distance(self.x[a, p], self.tool_p[0], self.tool_R[0])
            ti.atomic_min(self.min_dist[None], d)
