"""The substep's physics as Taichi functions: stencils, tool and wall contact, the material's
stress update, P2G and G2P of one particle or one node. Forward and adjoint kernels both build on
them. Every function that touches the tool, the walls or the material takes the environment ``e``
of its particle or node (`env_of`, `node_env`): one environment's tool and soil never meet
another's."""

# (no `from __future__ import annotations`: Taichi reads kernel annotations at definition time)

import taichi as ti

from celebi.sim.materials.base import DENSITY, POISSON, YOUNGS
from celebi.sim.mpm.storage import MASS_EPS, PENETRATION_RAMP, SLAB_CELLS
from celebi.sim.shovel import NORMAL_EPS


class Physics:
    """Mixin of `MPMKernels`: per-particle and per-node physics (``ti.func``)."""

    # ------------------------------------------------------------------ environments

    @ti.func
    def env_of(self, p):
        """The environment of particle p (a compile-time 0 in a batch of one)."""
        if ti.static(self.n_envs > 1):
            return p // self.N
        else:
            return 0

    @ti.func
    def node_env(self, I):
        """The environment of grid node I: environments lie side by side along x."""
        if ti.static(self.n_envs > 1):
            return I[0] // self.env_nx
        else:
            return 0

    @ti.func
    def node_position(self, I, e):
        """Position (m) of node I in its environment's container frame (in float32, ``origin + I·dx``
        lands a rounding error off the walls: see `container_bc`)."""
        if ti.static(self.n_envs > 1):
            return self.origin + (I - ti.Vector([e * self.env_nx, 0, 0])) * self.dx
        else:
            return self.origin + I * self.dx

    @ti.func
    def env_value(self, fld: ti.template(), e):
        """Environment e's entry of a per-environment field (0-D in a batch of one: `env_key`)."""
        if ti.static(self.n_envs > 1):
            return fld[e]
        else:
            return fld[None]

    # ------------------------------------------------------------------ stencils

    @ti.func
    def stencil(self, xp, e):
        """Lower corner ``base`` (a node of environment e) of the particle's 3×3×3 node block and
        its offset ``fx`` (cells) from it."""
        Xp = (xp - self.origin) * self.inv_dx
        base = ti.cast(ti.floor(Xp - 0.5), ti.i32)
        fx = Xp - base
        if ti.static(self.n_envs > 1):
            base[0] += e * self.env_nx
        return base, fx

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

    # ------------------------------------------------------------------ the tool and the walls

    @ti.func
    def tool_velocity(self, xw, e):
        """Velocity (m/s) over the substep of the tool's material point that ends at world point xw."""
        p0, R0 = self.env_value(self.p_start, e), self.env_value(self.R_start, e)
        p1, R1 = self.env_value(self.p_end, e), self.env_value(self.R_end, e)
        return (R1 @ (R0.transpose() @ (xw - p0)) + p1 - xw) / self.dt

    @ti.func
    def tool_distance(self, xw, p, R):
        """Signed distance (m) of world point xw to the tool at p, R, and its gradient (world frame): the
        outward unit normal, shorter than 1 where the shovel's plates blend (see `ShovelGeometry`)."""
        d, g_local = self.sdf(R.transpose() @ (xw - p))
        return d, R @ g_local

    @ti.func
    def near_tool(self, xw, margin, e):
        """Cheap test against the tool's bounding box (grown by ``margin``) at the substep's end pose:
        only points inside it need the SDF, which keeps the contact code off most particles and nodes."""
        R, p = self.env_value(self.R_end, e), self.env_value(self.p_end, e)
        q = R.transpose() @ (xw - p) - ti.Vector(self.tool_centre)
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
    def container_bc(self, xi, v, e):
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
                mu = self.env_value(self.wall_mu, e)
                if ti.static(a == 2):  # the floor has its own coefficient (the lid keeps the walls')
                    mu = ti.select(on_lo, self.env_value(self.floor_mu, e), mu)
                vn = ti.abs(v[a])
                vt = v
                vt[a] = 0.0
                vt_norm = ti.sqrt(vt.dot(vt) + 1e-20)
                vt = vt * ti.max(0.0, 1.0 - mu * vn / vt_norm)
                v = ti.select(lo or hi, vt, v)
        return v

    # ------------------------------------------------------------------ the material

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
    def parameter_vector(self, e):
        """Environment e's material parameters as one vector."""
        return ti.Vector([self.params[e, i] for i in ti.static(range(self.n_params))])

    @ti.func
    def particle_mass(self, e):
        return self.params[e, DENSITY] * self.p_vol[None]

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
        return self.stress_scale() * tau + self.particle_mass(self.env_of(p)) * self.C[a, p]

    @ti.func
    def return_map_and_stress(self, a, p):
        """F' and Jp' into frame b from the SVD in U, sig, V; the APIC/stress matrix ``affine``.
        Returns the material's (ε', principal stress), which the replay keeps for the adjoint."""
        b = 1 - a
        eps_new, jp_new, d = self.material_response(a, p, self.parameter_vector(self.env_of(p)))
        sig_new = ti.exp(eps_new)
        S_new = ti.Matrix([[sig_new[0], 0.0, 0.0], [0.0, sig_new[1], 0.0], [0.0, 0.0, sig_new[2]]])
        self.F[b, p] = self.U[p] @ S_new @ self.V[p].transpose()
        self.Jp[b, p] = jp_new
        self.affine[p] = self.affine_matrix(a, p, d)
        return eps_new, d

    # ------------------------------------------------------------------ transfers

    @ti.func
    def scatter(self, a, p, grid_mv: ti.template(), grid_m: ti.template(), exclusive: ti.template()):
        """P2G of particle p into grid_mv, grid_m: momentum (with the stress and APIC terms of
        ``affine``) and mass. ``exclusive``: no other thread writes these nodes now (the slab
        loops), so plain adds; otherwise atomic ones."""
        e = self.env_of(p)
        p_mass = self.particle_mass(e)
        base, fx = self.stencil(self.x[a, p], e)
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
        """Unrolled for one environment, so that it joins a kernel's serial part: a parallel loop of a
        few stores would cost a launch on the thread pool (~40 µs on a CPU) for nothing. A batch has
        B times the slabs, too many to unroll (compile time): a loop."""
        if ti.static(self.n_envs == 1):
            for i in ti.static(range(self.n_slabs)):
                self.slab_count[i] = 0
        else:
            for i in range(self.n_slabs):
                self.slab_count[i] = 0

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
        base, _ = self.stencil(self.x[a, p], self.env_of(p))
        i = ti.min(ti.max(base[0] // SLAB_CELLS, 0), self.n_slabs - 1)
        self.slab_ids[i, ti.atomic_add(self.slab_count[i], 1)] = p

    @ti.func
    def free_velocity(self, I):
        """Velocity of node I from its momentum, after gravity (before any contact)."""
        v = self.grid_mv[I] / ti.max(self.grid_m[I], MASS_EPS)
        v[2] -= self.dt * self.gravity
        return v

    @ti.func
    def node_contact(self, xi, v, e):
        """Node velocity after tool contact: full within the skin, fading linearly to none over the band
        beyond it, so that the grid velocity stays continuous in the tool pose (no jumps under finite
        differences)."""
        d, g = self.tool_distance(xi, self.env_value(self.p_end, e), self.env_value(self.R_end, e))
        n = g / ti.sqrt(g.dot(g) + NORMAL_EPS)
        vc = self.tool_velocity(xi, e)
        contact = ti.min(ti.max((self.skin + self.band - d) / self.band, 0.0), 1.0)
        return v + contact * (vc + self.coulomb(v - vc, n, self.env_value(self.tool_mu, e)) - v)

    @ti.func
    def node_near_tool(self, xi, e):
        return self.near_tool(xi, self.skin + self.band, e)

    @ti.func
    def node_output(self, I, xi, v, e):
        """Container walls. A node lighter than MASS_EPS keeps its (vanishing) momentum / MASS_EPS rather
        than being zeroed: zeroing would make the velocity jump as a node's mass crosses the threshold."""
        self.grid_v[I] = self.container_bc(xi, v, e)

    @ti.func
    def gather(self, a, p):
        base, fx = self.stencil(self.x[a, p], self.env_of(p))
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
    def particle_near_tool(self, xp, new_v, e):
        return self.near_tool(xp + self.dt * new_v, self.dx, e)

    @ti.func
    def particle_contact(self, xp, new_v, e):
        """Particle velocity after the tool: Coulomb friction ramping in over the first
        PENETRATION_RAMP cells of penetration (continuity), then a push out of the solid."""
        x_pred = xp + self.dt * new_v
        # (each use loads the pose anew: a shared local changes how Taichi's derived adjoint sums)
        d, g = self.tool_distance(x_pred, self.env_value(self.p_end, e), self.env_value(self.R_end, e))
        n = g / ti.sqrt(g.dot(g) + NORMAL_EPS)
        vc = self.tool_velocity(x_pred, e)
        contact = ti.min(ti.max(-d / (PENETRATION_RAMP * self.dx), 0.0), 1.0)
        new_v += contact * (vc + self.coulomb(new_v - vc, n, self.env_value(self.tool_mu, e)) - new_v)
        d2, g2 = self.tool_distance(
            xp + self.dt * new_v, self.env_value(self.p_end, e), self.env_value(self.R_end, e)
        )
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
