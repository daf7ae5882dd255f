"""Drucker–Prager sand on Hencky (log) strain, after Klar et al. 2016 with the volume correction
of Tampubolon et al. 2017, extended with cohesion (the cone's apex moves into tension).

All functions work on the singular values of the trial deformation gradient, in log space:
``eps = ln σ``. Branches are written with ``ti.select`` and every denominator is guarded, so the
reverse-mode code Taichi derives (which evaluates both sides) never meets 0/0.
"""

from __future__ import annotations

import taichi as ti

SIGMA_MIN = 0.05  # floor on singular values before the log: ln(0.05) ≈ -3, far beyond sand's elastic range
DEVIATOR_EPS = 1e-12  # η in ‖ε̂‖ = sqrt(ε̂·ε̂ + η): keeps d‖ε̂‖ finite under pure volumetric strain


@ti.func
def drucker_prager_alpha(phi):
    """Friction coefficient α = √(2/3)·2 sin φ / (3 − sin φ) of the cone (φ in radians)."""
    s = ti.sin(phi)
    return ti.sqrt(2.0 / 3.0) * 2.0 * s / (3.0 - s)


@ti.func
def cohesion_shift(c, phi):
    """Cone offset (Pa, on ‖τ̂‖) for cohesion c: √(2/3)·6 c cos φ / (3 − sin φ), the outer DP cone."""
    return ti.sqrt(2.0 / 3.0) * 6.0 * c * ti.cos(phi) / (3.0 - ti.sin(phi))


@ti.func
def sand_projection(sigma, jp, mu, lam, phi, cohesion):
    """Return map of the trial singular values ``sigma`` → (elastic log strain ε_new, new Jp).

    ``jp`` is the stored log-volume gained by earlier tension (volume correction). Cases:
    tension beyond the apex → project to the apex and store the excess in Jp; inside the cone →
    elastic; outside → radial return of the deviatoric part (Δγ > 0).
    """
    eps = ti.log(ti.max(sigma, SIGMA_MIN))
    tr = eps.sum() + jp
    alpha = drucker_prager_alpha(phi)
    k_c = cohesion_shift(cohesion, phi)
    bulk = 3.0 * lam + 2.0 * mu
    tr_apex = k_c / (ti.max(alpha, 1e-8) * bulk)
    eps_hat = eps - tr / 3.0
    norm = ti.sqrt(eps_hat.dot(eps_hat) + DEVIATOR_EPS)
    d_gamma = norm + alpha * bulk / (2.0 * mu) * tr - k_c / (2.0 * mu)
    returned = eps - ti.max(d_gamma, 0.0) / norm * eps_hat
    apex = ti.Vector([tr_apex, tr_apex, tr_apex]) / 3.0
    in_tension = tr >= tr_apex
    eps_new = ti.select(in_tension, apex, returned)
    jp_new = ti.select(in_tension, tr - tr_apex, 0.0)
    return eps_new, jp_new


@ti.func
def hencky_kirchhoff_stress(U, eps, mu, lam):
    """Kirchhoff stress τ = U diag(2μ ε + λ tr ε) Uᵀ of St. Venant–Kirchhoff energy on Hencky strain.

    Equal to P Fᵀ with the usual P = U diag(2μ ε/σ + λ tr ε/σ) Vᵀ, without the 1/σ factors.
    """
    d = 2.0 * mu * eps + lam * eps.sum()
    D = ti.Matrix([[d[0], 0.0, 0.0], [0.0, d[1], 0.0], [0.0, 0.0, d[2]]])
    return U @ D @ U.transpose()
