"""MLS-MPM substep kernels and their storage, in the order of the paper's Algorithm 1.

One substep reads particle frame ``a`` and writes frame ``b = 1 - a``:

    compute_F_tmp(a)   F_tmp = (I + Δt C) F
    svd()              F_tmp = U Σ Vᵀ                 (forward only; `svd_grad` is its hand-written adjoint)
    clear_grid()
    compute_stress(a)  return map → F', Jp', Kirchhoff stress τ → affine = −Δt V⁰ (4/Δx²) τ + m C
    p2g(a)             scatter momentum and mass to the 3×3×3 nodes
    grid_op(s)         momentum → velocity, gravity, tool contact at tool pose s+1, container walls
    g2p_gather(a)      gather v and C from the grid
    g2p(a, s)          particle–tool projection, container clamp, advect into frame b

The forward pass runs the same Taichi functions fused into fewer kernels (`elastoplastic` =
the first four, `g2p_fused` = the last two); the separate kernels exist for their adjoints.

The stencil transfers `p2g` and `g2p_gather` have hand-written adjoints (`p2g_adjoint`,
`g2p_gather_adjoint`): Taichi's derived adjoint of the unrolled 27-node stencil takes minutes to
compile on a CPU, and with a non-unrolled loop Taichi 1.7 gets it wrong. Every other kernel is
differentiated by Taichi.

Only two particle frames carry gradients; the simulator replays substeps from checkpoints and
a value-only substep buffer. Names follow the MLS-MPM equations (x, v, C, F, Jp; grid_mv, grid_m,
grid_v; Xp, base, fx, w, dpos, weight, affine).
"""

# (no `from __future__ import annotations`: Taichi reads kernel annotations at definition time)

import numpy as np
import taichi as ti

from celebi.sim.config import SceneConfig
from celebi.sim.materials import hencky_kirchhoff_stress, sand_projection
from celebi.sim.shovel import ShovelGeometry

GRID_PAD = 3  # cells of grid beyond each container wall: room for the B-spline stencil
MASS_EPS = 1e-12  # (kg) grid nodes lighter than this are empty
PENETRATION_RAMP = 0.1  # (cells) depth over which a particle inside the tool comes under full friction
STATE_WIDTH = 25  # floats per particle in a checkpoint: x 3, v 3, C 9, F 9, Jp 1


@ti.data_oriented
class MPMKernels:
    """Fields and kernels of one scene with ``n_particles`` particles (fixed at construction)."""

    def __init__(self, scene: SceneConfig, n_particles: int, dtype):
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
        self.geometry = ShovelGeometry.from_config(scene.tool)
        self.sdf = self.geometry.make_sdf()
        self.tool_radius = self.geometry.bounding_radius
        self.gravity = scene.time.gravity
        self.tool_mu = scene.tool.friction
        self.skin = scene.tool.contact_skin * self.dx
        self.band = max(self.skin, 0.05 * self.dx)  # width of the fade-out beyond the skin
        self.wall_mu = scene.container.friction
        self.boundary = scene.container.boundary
        self.svd_eps = 1e-12 if dtype == ti.f64 else 1e-6

        f, N, n_sub = dtype, self.N, self.n_sub
        self.x = ti.Vector.field(3, f, needs_grad=True)  # position
        self.v = ti.Vector.field(3, f, needs_grad=True)  # velocity
        self.C = ti.Matrix.field(3, 3, f, needs_grad=True)  # APIC affine velocity
        self.F = ti.Matrix.field(3, 3, f, needs_grad=True)  # elastic deformation gradient
        self.Jp = ti.field(f, needs_grad=True)  # log-volume gained in tension (volume correction)
        self.F_tmp = ti.Matrix.field(3, 3, f, needs_grad=True)  # trial deformation gradient
        self.U = ti.Matrix.field(3, 3, f, needs_grad=True)
        self.V = ti.Matrix.field(3, 3, f, needs_grad=True)
        self.sig = ti.Vector.field(3, f, needs_grad=True)  # singular values of F_tmp
        self.affine = ti.Matrix.field(3, 3, f, needs_grad=True)  # -Δt V⁰ (4/Δx²) τ + m C, scattered by p2g
        self.v_pic = ti.Vector.field(3, f, needs_grad=True)  # velocity gathered from the grid
        self.C_pic = ti.Matrix.field(3, 3, f, needs_grad=True)  # affine velocity gathered from the grid
        self.grid_mv = ti.Vector.field(3, f, needs_grad=True)  # grid momentum
        self.grid_m = ti.field(f, needs_grad=True)  # grid mass
        self.grid_v = ti.Vector.field(3, f, needs_grad=True)  # grid velocity after contact
        self.tool_p = ti.Vector.field(3, f, needs_grad=True)  # tool position at substeps 0..n_sub of a step
        self.tool_R = ti.Matrix.field(3, 3, f, needs_grad=True)  # tool rotation (columns: tool axes)
        self.E = ti.field(f, needs_grad=True)
        self.nu = ti.field(f, needs_grad=True)
        self.phi = ti.field(f, needs_grad=True)  # friction angle (rad)
        self.cohesion = ti.field(f, needs_grad=True)
        self.rho = ti.field(f, needs_grad=True)
        self.p_vol = ti.field(f)
        self.buf = ti.field(f)  # value-only substep states of one step, for the backward replay
        self.buf_U = ti.Matrix.field(3, 3, f)  # SVD of each replayed substep, so its adjoint need not redo it
        self.buf_V = ti.Matrix.field(3, 3, f)
        self.buf_sig = ti.Vector.field(3, f)
        self.buf_grid_mv = ti.Vector.field(3, f)  # grid of each replayed substep
        self.buf_grid_m = ti.field(f)
        self.buf_grid_v = ti.Vector.field(3, f)
        self.max_speed2 = ti.field(f)
        self.min_dist = ti.field(f)

        fb = ti.FieldsBuilder()
        fb.dense(ti.ij, (2, N)).place(self.x, self.v, self.C, self.F, self.Jp)
        fb.dense(ti.i, N).place(self.F_tmp, self.U, self.V, self.sig, self.affine, self.v_pic, self.C_pic)
        fb.dense(ti.ijk, self.grid_shape).place(self.grid_mv, self.grid_m, self.grid_v)
        fb.dense(ti.i, n_sub + 1).place(self.tool_p, self.tool_R)
        fb.place(
            self.E, self.nu, self.phi, self.cohesion, self.rho, self.p_vol, self.max_speed2, self.min_dist
        )
        fb.lazy_grad()
        fb.dense(ti.ijk, (n_sub, N, STATE_WIDTH)).place(self.buf)
        fb.dense(ti.ij, (n_sub, N)).place(self.buf_U, self.buf_V, self.buf_sig)
        fb.dense(ti.axes(0, 1, 2, 3), (n_sub, *self.grid_shape)).place(
            self.buf_grid_mv, self.buf_grid_m, self.buf_grid_v
        )
        self._tree = fb.finalize()

    def destroy(self) -> None:
        self._tree.destroy()

    @property
    def field_bytes(self) -> int:
        """Bytes held by these fields (values and gradients)."""
        per = 8 if self.dtype == ti.f64 else 4
        grad_particle = 2 * self.N * STATE_WIDTH + self.N * (9 + 9 + 9 + 3 + 9 + 3 + 9)
        grid = int(np.prod(self.grid_shape)) * 7
        tool = (self.n_sub + 1) * 12
        replay = self.n_sub * (self.N * (STATE_WIDTH + 21) + grid)
        return per * (2 * (grad_particle + grid + tool) + replay)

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
    def tool_velocity(self, xw, s):
        """Velocity (m/s) of the tool's material point at world point xw over substep s → s+1."""
        p0, R0, p1, R1 = self.tool_p[s], self.tool_R[s], self.tool_p[s + 1], self.tool_R[s + 1]
        return (R1 @ (R0.transpose() @ (xw - p0)) + p1 - xw) / self.dt

    @ti.func
    def tool_distance(self, xw, s):
        """Signed distance (m) and outward unit normal (world frame) of world point xw to the tool, pose s."""
        R = self.tool_R[s]
        d, n_local = self.sdf(R.transpose() @ (xw - self.tool_p[s]))
        return d, R @ n_local

    @ti.func
    def near_tool(self, xw, s, margin):
        """Cheap bounding-sphere test: only points this close need the tool's SDF (saves most of the grid)."""
        r = self.tool_radius + margin
        return (xw - self.tool_p[s]).norm_sqr() < r * r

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
        for a in ti.static(range(3)):
            lo = xi[a] <= 0.0 and v[a] < 0.0
            hi = xi[a] >= self.size[a] and v[a] > 0.0
            if ti.static(self.boundary == "sticky"):
                v = ti.select(xi[a] <= 0.0 or xi[a] >= self.size[a], ti.Vector.zero(self.dtype, 3), v)
            elif ti.static(self.boundary == "slip"):
                v[a] = ti.select(lo or hi, 0.0, v[a])
            else:
                vn = ti.abs(v[a])
                vt = v
                vt[a] = 0.0
                vt_norm = ti.sqrt(vt.dot(vt) + 1e-20)
                vt = vt * ti.max(0.0, 1.0 - self.wall_mu * vn / vt_norm)
                v = ti.select(lo or hi, vt, v)
        return v

    # ------------------------------------------------------------------ substep kernels

    @ti.func
    def trial_F(self, a, p):
        return (ti.Matrix.identity(self.dtype, 3) + self.dt * self.C[a, p]) @ self.F[a, p]

    @ti.func
    def store_svd(self, p, F_tmp):
        U, S, V = ti.svd(F_tmp, self.dtype)
        self.U[p] = U
        self.V[p] = V
        self.sig[p] = ti.Vector([S[0, 0], S[1, 1], S[2, 2]])

    @ti.kernel
    def compute_F_tmp(self, a: ti.i32):
        for p in range(self.N):
            self.F_tmp[p] = self.trial_F(a, p)

    @ti.kernel
    def svd(self):
        for p in range(self.N):
            self.store_svd(p, self.F_tmp[p])

    @ti.kernel
    def svd_grad(self):
        """Adjoint of `svd`: (dL/dU, dL/dΣ, dL/dV) → dL/dF_tmp.

        The classic formula U[diag(ḡΣ) + (K∘A_U)Σ + Σ(K∘A_V)]Vᵀ with K_ij = 1/(σ_j² − σ_i²) is
        rearranged per off-diagonal entry into K_ij σ_j (A_U + A_V)_ij − (A_V)_ij / (σ_i + σ_j):
        the first numerator vanishes with σ_i − σ_j for the isotropic functions used here, and the
        second part has no singular denominator, so resting sand (σ_i ≈ σ_j) gets clean gradients.
        """
        for p in range(self.N):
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
            self.F_tmp.grad[p] += U @ M @ V.transpose()

    @ti.kernel
    def clear_grid(self):
        for I in ti.grouped(self.grid_m):
            self.grid_mv[I] = ti.Vector.zero(self.dtype, 3)
            self.grid_m[I] = 0.0
            self.grid_v[I] = ti.Vector.zero(self.dtype, 3)

    @ti.func
    def return_map_and_stress(self, a, p):
        """F' and Jp' into frame b from the SVD in U, sig, V; the APIC/stress matrix ``affine``."""
        b = 1 - a
        E, nu = self.E[None], self.nu[None]
        mu = E / (2.0 * (1.0 + nu))
        lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
        U, V = self.U[p], self.V[p]
        eps_new, jp_new = sand_projection(
            self.sig[p], self.Jp[a, p], mu, lam, self.phi[None], self.cohesion[None]
        )
        sig_new = ti.exp(eps_new)
        S_new = ti.Matrix([[sig_new[0], 0.0, 0.0], [0.0, sig_new[1], 0.0], [0.0, 0.0, sig_new[2]]])
        self.F[b, p] = U @ S_new @ V.transpose()
        self.Jp[b, p] = jp_new
        tau = hencky_kirchhoff_stress(U, eps_new, mu, lam)
        p_mass = self.rho[None] * self.p_vol[None]
        self.affine[p] = (
            -self.dt * self.p_vol[None] * 4.0 * self.inv_dx * self.inv_dx * tau + p_mass * self.C[a, p]
        )

    @ti.kernel
    def compute_stress(self, a: ti.i32):
        for p in range(self.N):
            self.return_map_and_stress(a, p)

    @ti.kernel
    def elastoplastic(self, a: ti.i32):
        """Forward-only fusion of `compute_F_tmp`, `svd` and `compute_stress` (one pass over particles)."""
        for p in range(self.N):
            self.store_svd(p, self.trial_F(a, p))
            self.return_map_and_stress(a, p)

    @ti.kernel
    def p2g(self, a: ti.i32):
        for p in range(self.N):
            p_mass = self.rho[None] * self.p_vol[None]
            base, fx = self.stencil(self.x[a, p])
            w = self.weights(fx)
            mv = p_mass * self.v[a, p]
            A = self.affine[p]
            for offset in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
                dpos = (offset - fx) * self.dx
                weight = w[offset[0]][0] * w[offset[1]][1] * w[offset[2]][2]
                self.grid_mv[base + offset] += weight * (mv + A @ dpos)
                self.grid_m[base + offset] += weight * p_mass

    @ti.kernel
    def p2g_adjoint(self, a: ti.i32):
        """Hand-written adjoint of `p2g` (Taichi 1.7 mis-differentiates scatters in non-unrolled loops,
        and differentiating the unrolled scatter takes minutes to compile)."""
        for p in range(self.N):
            p_vol = self.p_vol[None]
            p_mass = self.rho[None] * p_vol
            xp, vp, A = self.x[a, p], self.v[a, p], self.affine[p]
            base, fx = self.stencil(xp)
            w, dw = self.weights(fx), self.dweights(fx)
            g_x = ti.Vector.zero(self.dtype, 3)
            g_v = ti.Vector.zero(self.dtype, 3)
            g_A = ti.Matrix.zero(self.dtype, 3, 3)
            g_mass = 0.0
            for offset in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
                dpos = (offset - fx) * self.dx
                weight, dweight = self.weight_and_gradient(w, dw, offset[0], offset[1], offset[2])
                g_mv = self.grid_mv.grad[base + offset]
                g_m = self.grid_m.grad[base + offset]
                momentum = p_mass * vp + A @ dpos
                g_x += dweight * self.inv_dx * (momentum.dot(g_mv) + p_mass * g_m) - weight * (
                    A.transpose() @ g_mv
                )
                g_v += weight * p_mass * g_mv
                g_A += weight * g_mv.outer_product(dpos)
                g_mass += weight * (vp.dot(g_mv) + g_m)
            self.x.grad[a, p] += g_x
            self.v.grad[a, p] += g_v
            self.affine.grad[p] += g_A
            self.rho.grad[None] += g_mass * p_vol

    @ti.kernel
    def grid_op(self, s: ti.i32):
        for I in ti.grouped(self.grid_m):
            m = self.grid_m[I]
            v = self.grid_mv[I] / ti.max(m, MASS_EPS)
            v[2] -= self.dt * self.gravity
            xi = self.origin + I * self.dx
            if self.near_tool(xi, s + 1, self.skin + self.band):
                d, n = self.tool_distance(xi, s + 1)
                vc = self.tool_velocity(xi, s)
                # full contact within the skin, fading linearly to none over the band beyond it: the
                # grid velocity stays continuous in the tool pose, so finite differences see no jumps
                contact = ti.min(ti.max((self.skin + self.band - d) / self.band, 0.0), 1.0)
                v += contact * (vc + self.coulomb(v - vc, n, self.tool_mu) - v)
            v = self.container_bc(xi, v)
            self.grid_v[I] = ti.select(m > MASS_EPS, v, ti.Vector.zero(self.dtype, 3))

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

    @ti.kernel
    def g2p_gather(self, a: ti.i32):
        for p in range(self.N):
            self.v_pic[p], self.C_pic[p] = self.gather(a, p)

    @ti.kernel
    def g2p_gather_adjoint(self, a: ti.i32):
        """Hand-written adjoint of `g2p_gather` (see `p2g_adjoint`)."""
        for p in range(self.N):
            base, fx = self.stencil(self.x[a, p])
            w, dw = self.weights(fx), self.dweights(fx)
            gv_pic, gC_pic = self.v_pic.grad[p], self.C_pic.grad[p]
            k = 4.0 * self.inv_dx * self.inv_dx
            g_x = ti.Vector.zero(self.dtype, 3)
            for offset in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
                dpos = (offset - fx) * self.dx
                weight, dweight = self.weight_and_gradient(w, dw, offset[0], offset[1], offset[2])
                g_v = self.grid_v[base + offset]
                self.grid_v.grad[base + offset] += weight * (gv_pic + k * (gC_pic @ dpos))
                g_x += dweight * self.inv_dx * (g_v.dot(gv_pic) + k * g_v.dot(gC_pic @ dpos))
                g_x -= k * weight * (gC_pic.transpose() @ g_v)
            self.x.grad[a, p] += g_x

    @ti.func
    def collide_and_advect(self, a, p, s, new_v, new_C):
        """Particle–tool projection (Coulomb, then out of the solid), container clamp, frame b."""
        b = 1 - a
        xp = self.x[a, p]
        x_pred = xp + self.dt * new_v
        if self.near_tool(x_pred, s + 1, self.dx):
            d, n = self.tool_distance(x_pred, s + 1)
            vc = self.tool_velocity(x_pred, s)
            # friction ramps in over the first PENETRATION_RAMP cells of penetration (continuity)
            contact = ti.min(ti.max(-d / (PENETRATION_RAMP * self.dx), 0.0), 1.0)
            new_v += contact * (vc + self.coulomb(new_v - vc, n, self.tool_mu) - new_v)
            d2, n2 = self.tool_distance(xp + self.dt * new_v, s + 1)
            new_v += ti.select(d2 < 0.0, -d2 / self.dt, 0.0) * n2
        x_new = xp + self.dt * new_v
        for k in ti.static(range(3)):
            outside = x_new[k] < 0.0 or x_new[k] > self.size[k]
            new_v[k] = ti.select(outside, 0.0, new_v[k])
            x_new[k] = ti.min(ti.max(x_new[k], 0.0), self.size[k])
        self.x[b, p] = x_new
        self.v[b, p] = new_v
        self.C[b, p] = new_C

    @ti.kernel
    def g2p(self, a: ti.i32, s: ti.i32):
        for p in range(self.N):
            self.collide_and_advect(a, p, s, self.v_pic[p], self.C_pic[p])

    @ti.kernel
    def g2p_fused(self, a: ti.i32, s: ti.i32):
        """Forward-only fusion of `g2p_gather` and `g2p`."""
        for p in range(self.N):
            new_v, new_C = self.gather(a, p)
            self.collide_and_advect(a, p, s, new_v, new_C)

    def substep(self, a: int, s: int, cache: bool = False) -> None:
        """One substep from frame a to frame b; ``cache`` keeps its SVD and grid for `substep_grad`."""
        self.clear_grid()
        self.elastoplastic(a)
        self.p2g(a)
        self.grid_op(s)
        self.g2p_fused(a, s)
        if cache:
            self.save_substep_cache(s)

    def substep_grad(self, a: int, s: int) -> None:
        """Adjoint of `substep`: frame ``a`` must hold the substep's input state (gradients zero) and
        the substep must have been run with ``cache=True`` since.

        Restores the cached SVD and grid, recomputes the cheap per-particle intermediates, then
        runs the adjoint kernels in reverse order.
        """
        self.load_substep_cache(s)
        self.compute_stress(a)
        self.g2p_gather(a)
        self.clear_temp_grads()
        self.g2p.grad(a, s)
        self.g2p_gather_adjoint(a)
        self.grid_op.grad(s)
        self.p2g_adjoint(a)
        self.compute_stress.grad(a)
        self.svd_grad()
        self.compute_F_tmp.grad(a)

    @ti.kernel
    def save_substep_cache(self, s: ti.i32):
        for p in range(self.N):
            self.buf_U[s, p] = self.U[p]
            self.buf_V[s, p] = self.V[p]
            self.buf_sig[s, p] = self.sig[p]
        for I in ti.grouped(self.grid_m):
            self.buf_grid_mv[s, I[0], I[1], I[2]] = self.grid_mv[I]
            self.buf_grid_m[s, I[0], I[1], I[2]] = self.grid_m[I]
            self.buf_grid_v[s, I[0], I[1], I[2]] = self.grid_v[I]

    @ti.kernel
    def load_substep_cache(self, s: ti.i32):
        for p in range(self.N):
            self.U[p] = self.buf_U[s, p]
            self.V[p] = self.buf_V[s, p]
            self.sig[p] = self.buf_sig[s, p]
        for I in ti.grouped(self.grid_m):
            self.grid_mv[I] = self.buf_grid_mv[s, I[0], I[1], I[2]]
            self.grid_m[I] = self.buf_grid_m[s, I[0], I[1], I[2]]
            self.grid_v[I] = self.buf_grid_v[s, I[0], I[1], I[2]]

    # ------------------------------------------------------------------ state movement

    @ti.kernel
    def clear_temp_grads(self):
        for I in ti.grouped(self.grid_m):
            self.grid_mv.grad[I] = ti.Vector.zero(self.dtype, 3)
            self.grid_m.grad[I] = 0.0
            self.grid_v.grad[I] = ti.Vector.zero(self.dtype, 3)
        for p in range(self.N):
            self.F_tmp.grad[p] = ti.Matrix.zero(self.dtype, 3, 3)
            self.U.grad[p] = ti.Matrix.zero(self.dtype, 3, 3)
            self.V.grad[p] = ti.Matrix.zero(self.dtype, 3, 3)
            self.sig.grad[p] = ti.Vector.zero(self.dtype, 3)
            self.affine.grad[p] = ti.Matrix.zero(self.dtype, 3, 3)
            self.v_pic.grad[p] = ti.Vector.zero(self.dtype, 3)
            self.C_pic.grad[p] = ti.Matrix.zero(self.dtype, 3, 3)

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
    def save_to_buffer(self, a: ti.i32, s: ti.i32):
        for p in range(self.N):
            self.pack(a, p, self.buf, s)

    @ti.kernel
    def load_from_buffer_zero_grad(self, a: ti.i32, s: ti.i32):
        for p in range(self.N):
            self.unpack(a, p, self.buf, s)
            self.zero_frame_grad(a, p)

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
            self.x[dst, p] = self.x[src, p]
            self.v[dst, p] = self.v[src, p]
            self.C[dst, p] = self.C[src, p]
            self.F[dst, p] = self.F[src, p]
            self.Jp[dst, p] = self.Jp[src, p]

    @ti.kernel
    def move_grad(self, src: ti.i32, dst: ti.i32):
        """Adjoint of `copy_frame(dst, src)`: gradients move from frame src to frame dst; src's are zeroed."""
        for p in range(self.N):
            self.x.grad[dst, p] = self.x.grad[src, p]
            self.v.grad[dst, p] = self.v.grad[src, p]
            self.C.grad[dst, p] = self.C.grad[src, p]
            self.F.grad[dst, p] = self.F.grad[src, p]
            self.Jp.grad[dst, p] = self.Jp.grad[src, p]
            self.zero_frame_grad(src, p)

    @ti.kernel
    def probe(self, a: ti.i32):
        """Largest squared particle speed and smallest particle–tool distance (tool pose 0 of the step)."""
        for p in range(self.N):
            v = self.v[a, p]
            ti.atomic_max(self.max_speed2[None], v.dot(v))
            d, _ = self.tool_distance(self.x[a, p], 0)
            ti.atomic_min(self.min_dist[None], d)
