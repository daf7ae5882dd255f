"""3×3 SVD for the stress update: cyclic Jacobi on FᵀF from a warm start, then U = F V Σ⁻¹.

Taichi's `ti.svd` (Sifakis et al.'s quaternion Jacobi + Givens QR, a fixed 5 sweeps in float32)
was about two thirds of a forward substep. Here the eigen-decomposition FᵀF = V Σ² Vᵀ starts from
a given rotation V₀ — the particle's V of the previous substep, in which V₀ᵀ FᵀF V₀ is diagonal
but for the substep's small change — rotates only the pairs that are not yet diagonal at the
precision's resolution and stops at the first sweep without a rotation; U = F V Σ⁻¹ makes
F = U Σ Vᵀ hold to rounding by construction. From V₀ = I it is the plain cyclic Jacobi.
Measured on 8,192 deformation gradients (docs/simulator.md): from V₀ = I ~3.7× faster than
`ti.svd` in float32, with smaller reconstruction and orthogonality errors; warm-started, the
benchmark push's stress-update loop takes 0.6-0.65 of its time from V₀ = I (kernel profiler, one
thread). V is a product of rotations (det V = 1) and σᵢ ≥ 0; for an inverted F (det F < 0) U is
a reflection instead of σ₃ being negative, which the sand model's log-strain could not take
either way. The singular values are not sorted: everything downstream is isotropic, and
`MPMKernels.svd_adjoint` needs no order.
"""

import taichi as ti

# per precision: (largest number of sweeps, size² of an off-diagonal entry relative to the product of
# its two diagonal entries below which the pair counts as diagonal)
JACOBI = {ti.f32: (4, 1e-14), ti.f64: (6, 1e-30)}
SIGMA_FLOOR = 1e-12  # σ below this is taken as this in U = F V Σ⁻¹ (a collapsed particle)


def make_svd(dtype):
    """``svd(F, V0) -> (U, σ, V)`` as a Taichi function for ``dtype`` (ti.f32 or ti.f64); ``V0`` is a
    rotation to start the iteration from (the identity when nothing better is known)."""
    sweeps, tol = JACOBI[dtype]

    @ti.func
    def svd(F, V0):
        V = V0
        A = V.transpose() @ (F.transpose() @ F) @ V
        for _ in range(sweeps):
            rotated = False
            for p, q in ti.static(((0, 1), (0, 2), (1, 2))):
                r = ti.static(3 - p - q)
                apq = A[p, q]
                # rotate only a pair that is not yet diagonal at this precision (skips most pairs
                # of a warm start)
                if apq * apq > tol * ti.abs(A[p, p] * A[q, q]):
                    rotated = True
                    # the rotation that zeroes A[p, q] (Numerical Recipes' stable form, |t| ≤ 1)
                    theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                    t = ti.select(theta >= 0.0, 1.0, -1.0) / (ti.abs(theta) + ti.sqrt(theta * theta + 1.0))
                    c = 1.0 / ti.sqrt(t * t + 1.0)
                    s = t * c
                    A[p, p] -= t * apq
                    A[q, q] += t * apq
                    A[p, q] = 0.0
                    A[q, p] = 0.0
                    arp, arq = A[r, p], A[r, q]
                    A[r, p] = c * arp - s * arq
                    A[p, r] = A[r, p]
                    A[r, q] = s * arp + c * arq
                    A[q, r] = A[r, q]
                    for k in ti.static(range(3)):
                        vkp, vkq = V[k, p], V[k, q]
                        V[k, p] = c * vkp - s * vkq
                        V[k, q] = s * vkp + c * vkq
            if not rotated:
                break
        sig = ti.Vector([ti.sqrt(ti.max(A[i, i], 0.0)) for i in ti.static(range(3))])
        FV = F @ V
        inv = 1.0 / ti.max(sig, SIGMA_FLOOR)
        U = ti.Matrix.zero(dtype, 3, 3)
        for i, k in ti.static(ti.ndrange(3, 3)):
            U[i, k] = FV[i, k] * inv[k]
        return U, sig, V

    return svd
