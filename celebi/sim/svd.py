"""3×3 SVD for the stress update: cyclic Jacobi on FᵀF, then U = F V Σ⁻¹.

Taichi's `ti.svd` (Sifakis et al.'s quaternion Jacobi + Givens QR, a fixed 5 sweeps in float32)
was about two thirds of a forward substep. Here the eigen-decomposition FᵀF = V Σ² Vᵀ stops as soon
as the off-diagonal part is below the precision's resolution — resting and slowly deforming sand is
nearly diagonal after one sweep — and U = F V Σ⁻¹ makes F = U Σ Vᵀ hold to rounding by construction.
Measured on 8,192 deformation gradients (docs/simulator.md): ~3.7× faster than `ti.svd` in float32,
with smaller reconstruction and orthogonality errors. V is a product of rotations (det V = 1) and
σᵢ ≥ 0; for an inverted F (det F < 0) U is a reflection instead of σ₃ being negative, which the
sand model's log-strain could not take either way. The singular values are not sorted: everything
downstream is isotropic, and `MPMKernels.svd_adjoint` needs no order.
"""

import taichi as ti

# per precision: (largest number of sweeps, relative size² of the off-diagonal part at which to stop)
JACOBI = {ti.f32: (4, 1e-14), ti.f64: (6, 1e-30)}
SIGMA_FLOOR = 1e-12  # σ below this is taken as this in U = F V Σ⁻¹ (a collapsed particle)


def make_svd(dtype):
    """``svd(F) -> (U, σ, V)`` as a Taichi function for ``dtype`` (ti.f32 or ti.f64)."""
    sweeps, tol = JACOBI[dtype]

    @ti.func
    def svd(F):
        A = F.transpose() @ F
        V = ti.Matrix.identity(dtype, 3)
        for _ in range(sweeps):
            off = A[0, 1] * A[0, 1] + A[0, 2] * A[0, 2] + A[1, 2] * A[1, 2]
            if off <= tol * (A[0, 0] * A[0, 0] + A[1, 1] * A[1, 1] + A[2, 2] * A[2, 2]):
                break
            for p, q in ti.static(((0, 1), (0, 2), (1, 2))):
                r = ti.static(3 - p - q)
                apq = A[p, q]
                rotate = ti.abs(apq) > 1e-30
                # the rotation that zeroes A[p, q] (Numerical Recipes' stable form, |t| ≤ 1)
                theta = (A[q, q] - A[p, p]) / (2.0 * ti.select(rotate, apq, 1.0))
                t = ti.select(theta >= 0.0, 1.0, -1.0) / (ti.abs(theta) + ti.sqrt(theta * theta + 1.0))
                t = ti.select(rotate, t, 0.0)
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
        sig = ti.Vector([ti.sqrt(ti.max(A[i, i], 0.0)) for i in ti.static(range(3))])
        FV = F @ V
        U = ti.Matrix.zero(dtype, 3, 3)
        for i, k in ti.static(ti.ndrange(3, 3)):
            U[i, k] = FV[i, k] / ti.max(sig[k], SIGMA_FLOOR)
        return U, sig, V

    return svd
