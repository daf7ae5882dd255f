"""Particle state in and out of the fields: checkpoints, frame copies, parameters, probes."""

# (no `from __future__ import annotations`: Taichi reads kernel annotations at definition time)

import taichi as ti


class StateMovement:
    """Mixin of `MPMKernels`: moving particle state and reading it back."""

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
        for p in range(self.NP):
            self.pack(a, p, store, i)

    @ti.kernel
    def load_checkpoint(self, a: ti.i32, store: ti.types.ndarray(), i: ti.i32):
        for p in range(self.NP):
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
        for p in range(self.NP):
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
        for p in range(self.NP):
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
        """Each particle's copy of its environment's material parameters (`particle_params`), after
        they change."""
        for p in range(self.NP):
            self.particle_params[p] = self.parameter_vector(self.env_of(p))

    @ti.kernel
    def probe(self, a: ti.i32):
        """Per environment, the largest squared particle speed and the smallest particle–tool distance
        (tool pose 0 of the step)."""
        for e in ti.static(range(self.n_envs)):
            self.max_speed2[e] = 0.0
            self.min_dist[e] = ti.math.inf
        for p in range(self.NP):
            e = self.env_of(p)
            v = self.v[a, p]
            ti.atomic_max(self.max_speed2[e], v.dot(v))
            d, _ = self.tool_distance(self.x[a, p], self.tool_p[e, 0], self.tool_R[e, 0])
            ti.atomic_min(self.min_dist[e], d)
