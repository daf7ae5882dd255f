"""The forward substep, one kernel launch for the whole batch (mpm88's loop, with a tool, walls,
frozen particles and a record for the adjoint)."""

# (no `from __future__ import annotations`: Taichi reads kernel annotations at definition time)

import taichi as ti

from celebi.sim.mpm.storage import (
    SLOT_EPS,
    SLOT_GRID_V,
    SLOT_M,
    SLOT_MV,
    SLOT_SIG,
    SLOT_STRESS,
    SLOT_U,
    SLOT_V,
    SLOT_VPIC,
    ReplaySlots,
)


class Forward:
    """Mixin of `MPMKernels`: the forward substep and its record."""

    @ti.func
    def set_pose(self, s):
        for e in ti.static(range(self.n_envs)):
            self.p_start[ti.static(self.env_key(e))] = self.tool_p[e, s]
            self.R_start[ti.static(self.env_key(e))] = self.tool_R[e, s]
            self.p_end[ti.static(self.env_key(e))] = self.tool_p[e, s + 1]
            self.R_end[ti.static(self.env_key(e))] = self.tool_R[e, s + 1]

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
            if ti.static(self.sleep):  # the frozen particles' share, scattered once per step
                self.grid_mv[I] = self.sleep_mv[I]
                self.grid_m[I] = self.sleep_m[I]
            else:
                self.grid_mv[I] = ti.Vector.zero(self.dtype, 3)
                self.grid_m[I] = 0.0
        for p in range(self.NP):  # stress update
            if ti.static(self.sleep):
                if self.asleep[p]:
                    self.sleeping_particle(a, p, row, particles)
                else:
                    self.stress_update(a, p, s, row, particles)
                    self.list_by_slab(a, p)
            else:
                self.stress_update(a, p, s, row, particles)
                self.list_by_slab(a, p)
        # P2G without atomics on a CPU (its atomic float add costs more than the rest of the stencil):
        # slabs in parallel (`slab_at` deals them to the threads), every other slab at a time (their
        # stencils are disjoint), each slab's particles in order. On a GPU: every particle, atomics
        if ti.static(self.atomic_scatter):
            for p in range(self.NP):
                if not self.frozen(p):
                    self.scatter(a, p, self.grid_mv, self.grid_m, False)
        else:
            for colour in ti.static(range(2)):
                for i in range(self.slab_loop[colour]):
                    slab, count = self.slab_at(i, colour)
                    for q in range(count):
                        self.scatter(a, self.slab_ids[slab, q], self.grid_mv, self.grid_m, True)
        for I in ti.grouped(self.grid_m):  # grid update: gravity, the tool, the walls
            e = self.node_env(I)
            v = self.free_velocity(I)
            xi = self.node_position(I, e)
            if self.node_near_tool(xi, e):
                v = self.node_contact(xi, v, e)
            self.node_output(I, xi, v, e)
            if row >= 0:
                self.record_node(I, row, nodes)
        for p in range(self.NP):  # G2P, the tool, advection
            if ti.static(self.sleep):
                if not self.asleep[p]:
                    self.g2p(a, p, row, particles)
            else:
                self.g2p(a, p, row, particles)

    @ti.func
    def frozen(self, p):
        """Whether particle p is frozen this step (never, without the frozen-particle code)."""
        if ti.static(self.sleep):
            return self.asleep[p] == 1
        else:
            return False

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
        """A frozen particle stays as it is; its SVD, ε', τ and affine are `refresh_sleep`'s."""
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
        e = self.env_of(p)
        if self.particle_near_tool(xp, new_v, e):
            new_v = self.particle_contact(xp, new_v, e)
        self.advect(a, p, new_v, new_C)

    def substep(self, a: int, s: int, slots: ReplaySlots | None = None, row: int = -1) -> None:
        """One substep from frame a to frame b; recorded for `substep_grad` in ``row`` of ``slots``
        if given."""
        if slots is None:
            slots, row = self.no_slots, -1
        self.substep_kernel(a, s, row, slots.particles, slots.nodes)
