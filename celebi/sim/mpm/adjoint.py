"""The substep's adjoint: seven kernels, `MPMKernels.substep_grad`. What is hand-written and what
Taichi derives, and why, is in `celebi.sim.kernels`' docstring."""

# (no `from __future__ import annotations`: Taichi reads kernel annotations at definition time)

import taichi as ti

from celebi.sim.materials.base import DENSITY
from celebi.sim.mpm.storage import ReplaySlots


class Adjoint:
    """Mixin of `MPMKernels`: the adjoint of one substep."""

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
        for e in ti.static(range(self.n_envs)):
            self.p_start.grad[ti.static(self.env_key(e))] = ti.Vector.zero(self.dtype, 3)
            self.R_start.grad[ti.static(self.env_key(e))] = ti.Matrix.zero(self.dtype, 3, 3)
            self.p_end.grad[ti.static(self.env_key(e))] = ti.Vector.zero(self.dtype, 3)
            self.R_end.grad[ti.static(self.env_key(e))] = ti.Matrix.zero(self.dtype, 3, 3)
        self.clear_slab_counts()
        for p in range(self.NP):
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
            e = self.node_env(I)
            xi = self.node_position(I, e)
            near = self.node_near_tool(xi, e)
            self.node_near[I] = ti.cast(near, ti.i32)
            if near:
                self.near_nodes[ti.atomic_add(self.n_near[1], 1)] = I
                self.grid_v_tool[I] = self.node_contact(xi, self.free_velocity(I), e)

    @ti.func
    def awake_particle_inputs(self, a, p):
        """`adjoint_inputs` for a particle that moved: its tool-list entry, contact velocity, slab and
        the adjoint of its advection."""
        self.zero_frame_grad(a, p)
        e = self.env_of(p)
        near = self.particle_near_tool(self.x[a, p], self.v_pic[p], e)
        self.tool_near[p] = ti.cast(near, ti.i32)
        new_v = self.v_pic[p]
        if near:
            self.near_ids[ti.atomic_add(self.n_near[0], 1)] = p
            new_v = self.particle_contact(self.x[a, p], new_v, e)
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
        e = self.node_env(I)
        self.grid_v_tool[I] = self.node_contact(self.node_position(I, e), self.free_velocity(I), e)

    @ti.func
    def contact_listed_particle(self, a, i):
        p = self.near_ids[i]
        self.v_tool[p] = self.particle_contact(self.x[a, p], self.v_pic[p], self.env_of(p))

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
        disjoint — and each slab's particles in order. On a GPU every moved particle at once, with
        atomic adds (`Storage.atomic_scatter`)."""
        if ti.static(self.atomic_scatter):
            for p in range(self.NP):
                if not self.frozen(p):
                    self.gather_adjoint_particle(a, p, False)
        else:
            for colour in ti.static(range(2)):
                for i in range(self.slab_loop[colour]):
                    slab, count = self.slab_at(i, colour)
                    for q in range(count):
                        self.gather_adjoint_particle(a, self.slab_ids[slab, q], True)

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
    def gather_adjoint_particle(self, a, p, exclusive: ti.template()):
        base, fx = self.stencil(self.x[a, p], self.env_of(p))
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
            if ti.static(exclusive):  # no other thread's node
                self.grid_v.grad[node] = self.grid_v.grad[node] + weight * g_node
            else:
                self.grid_v.grad[node] += weight * g_node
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
                e = self.node_env(I)
                v = self.free_velocity(I)
                if self.node_near[I]:
                    v = self.grid_v_tool[I]
                self.node_output(I, self.node_position(I, e), v, e)

    @ti.kernel
    def p2g_adjoint(self, a: ti.i32):
        """Hand-written adjoints of `scatter` (see `g2p_gather_adjoint`) and of the stress update's
        assembly from the material's principal values — F' = U exp(ε') Vᵀ, τ = U diag(τᵢ) Uᵀ,
        affine = −Δt V⁰ (4/Δx²) τ + m C — leaving dL/dε' and dL/dτᵢ for the material's derived
        adjoint (`material_kernel`) and dL/dU, dL/dV for the SVD's. With sleeping particles, the grid's
        gradient is also summed into their share's (`sleeping_particle_adjoint`)."""
        for p in range(self.NP):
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
        e = self.env_of(p)
        p_mass = self.particle_mass(e)
        d = self.stress[p]
        xp, vp, A = self.x[a, p], self.v[a, p], self.affine_matrix(a, p, d)
        base, fx = self.stencil(xp, e)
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
        for p in range(self.NP):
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
        for e in ti.static(range(self.n_envs)):
            self.tool_p.grad[e, s] += self.p_start.grad[ti.static(self.env_key(e))]
            self.tool_R.grad[e, s] += self.R_start.grad[ti.static(self.env_key(e))]
            self.tool_p.grad[e, s + 1] += self.p_end.grad[ti.static(self.env_key(e))]
            self.tool_R.grad[e, s + 1] += self.R_end.grad[ti.static(self.env_key(e))]
        for p in range(self.NP):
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
