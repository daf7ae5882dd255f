"""Frozen particles: soil that sleeps (`solver.sleep`), and in a batch every particle of an
environment that is not simulated in a step. A frozen particle is copied through the step's
substeps, and its share of the grid is scattered once per step (`refresh_sleep`) and reversed once
(`refresh_sleep_grad`)."""

# (no `from __future__ import annotations`: Taichi reads kernel annotations at definition time)

import taichi as ti

from celebi.sim.mpm.storage import ENV_HELD, ENV_SLEEP


class Sleeping:
    """Mixin of `MPMKernels`: which particles are frozen, and their share of the grid."""

    @ti.kernel
    def update_sleep(self, rest_speed: float):
        """Which particles are frozen through the step that starts now (frame 0, tool pose 0), by
        each environment's `env_mode`: ENV_HELD freezes all of them, ENV_AWAKE none, ENV_SLEEP
        applies the sleeping rule with the environment's `sleep_reach` (m).

        A particle is calm when it is slower than ``rest_speed`` (m/s), farther than the reach from
        the tool, and no particle faster than ``rest_speed`` shares a node of its stencil; it
        sleeps once it has been calm at two step boundaries in a row, i.e. stayed calm through a
        whole simulated step (sampled soil at v = 0 is not calm after its first step: it falls).
        A sleeping particle wakes as soon as it is not calm. Only the rule counts calm steps: a
        held environment's count stays as it was, as if its step had not happened."""
        for I in ti.grouped(self.node_hot):
            self.node_hot[I] = 0
        for p in range(self.NP):
            v = self.v[0, p]
            e = self.env_of(p)
            if self.env_mode[e] == ENV_SLEEP and v.dot(v) >= rest_speed * rest_speed:
                base, _ = self.stencil(self.x[0, p], e)
                for offset in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
                    self.node_hot[base + offset] = 1
        for e in ti.static(range(self.n_envs)):
            self.n_awake[e] = 0
        for p in range(self.NP):
            e = self.env_of(p)
            mode = self.env_mode[e]
            if mode == ENV_SLEEP:
                v = self.v[0, p]
                d, _ = self.tool_distance(self.x[0, p], self.tool_p[e, 0], self.tool_R[e, 0])
                base, _ = self.stencil(self.x[0, p], e)
                hot = 0
                for offset in ti.static(ti.grouped(ti.ndrange(3, 3, 3))):
                    hot = ti.max(hot, self.node_hot[base + offset])
                calm = v.dot(v) < rest_speed * rest_speed and d > self.sleep_reach[e] and hot == 0
                count = ti.select(calm, ti.min(self.calm[p] + 1, 2), 0)
                self.calm[p] = count
                self.asleep[p] = ti.cast(count >= 2, ti.i32)
            else:
                self.asleep[p] = ti.cast(mode == ENV_HELD, ti.i32)
            self.n_awake[e] += 1 - self.asleep[p]

    @ti.kernel
    def refresh_sleep(self):
        """The frozen particles' SVD, stress, APIC matrix and share of the grid, from their state in
        frame 0: constant through the step, so computed once instead of every substep."""
        for I in ti.grouped(self.sleep_m):
            self.sleep_mv[I] = ti.Vector.zero(self.dtype, 3)
            self.sleep_m[I] = 0.0
        for p in range(self.NP):
            if self.asleep[p]:
                self.store_svd(p, self.trial_F(0, p), False)
                eps_new, d = self.return_map_and_stress(0, p)  # (its F', Jp' in frame 1 are overwritten)
                self.eps_new[p] = eps_new
                self.stress[p] = d
        for p in range(self.NP):
            if self.asleep[p]:
                self.scatter(0, p, self.sleep_mv, self.sleep_m, False)

    @ti.kernel
    def sleeping_share_adjoint(self):
        """Adjoint of `refresh_sleep`'s scatter: the frozen particles' frame-0 state from the gradient of
        their share of the grid, summed over the step's substeps."""
        for p in range(self.NP):
            if self.asleep[p]:
                self.p2g_adjoint_particle(0, p, self.sleep_mv, self.sleep_m, False)

    @ti.kernel
    def sleeping_svd_adjoint(self):
        for p in range(self.NP):
            if self.asleep[p]:
                self.trial_F_adjoint_particle(0, p)

    def refresh_sleep_grad(self) -> None:
        """Adjoint of `refresh_sleep` (scatter, material, SVD of the frozen particles), after the
        adjoint of a step's first substep, from the step's ``sleep_mv.grad`` and ``sleep_m.grad``."""
        self.sleeping_share_adjoint()
        self.material_kernel.grad(0, True)
        self.sleeping_svd_adjoint()
