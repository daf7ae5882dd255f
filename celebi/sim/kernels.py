"""MLS-MPM substep kernels and their storage, in the order of the paper's Algorithm 1, for a batch
of B environments of one layout (`celebi.sim.mpm.storage`: particles one environment after the
other, grids side by side; every kernel launch runs all of them).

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

The class is put together from one module per job in `celebi.sim.mpm`: ``storage`` (fields and
layout), ``physics`` (per-particle and per-node functions), ``forward`` (the substep), ``adjoint``
(its seven adjoint kernels), ``sleeping`` (frozen particles) and ``state`` (checkpoints, copies,
probes).
"""

import taichi as ti

from celebi.sim.mpm.adjoint import Adjoint
from celebi.sim.mpm.forward import Forward
from celebi.sim.mpm.physics import Physics
from celebi.sim.mpm.sleeping import Sleeping
from celebi.sim.mpm.state import StateMovement
from celebi.sim.mpm.storage import (
    ENV_AWAKE,
    ENV_HELD,
    ENV_SLEEP,
    FRICTION_FIELDS,
    GRID_PAD,
    STATE_WIDTH,
    ReplaySlots,
    Storage,
)

__all__ = [
    "ENV_AWAKE", "ENV_HELD", "ENV_SLEEP", "FRICTION_FIELDS", "GRID_PAD", "STATE_WIDTH", "MPMKernels",
    "ReplaySlots",
]


@ti.data_oriented
class MPMKernels(Storage, Physics, Forward, Adjoint, Sleeping, StateMovement):
    """Fields and kernels of ``n_envs`` environments of one scene, ``n_particles`` particles each
    (fixed at construction)."""
