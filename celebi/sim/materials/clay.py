"""Clay (cohesive, plastic soil): von Mises plasticity on Hencky (log) strain, as PlasticineLab and
the Celebi authors' DPSI identify for dough and clay.

Plastic flow is isochoric: the return map shrinks only the deviatoric log strain, so the volume
stays elastic, and clay keeps no plastic scalar state (``jp`` passes through unchanged).
"""

from __future__ import annotations

from typing import Literal

from celebi.config_io import PositiveFloat
from celebi.sim.materials.base import DEVIATOR_EPS, SIGMA_MIN, Material


class Clay(Material):
    """Elastic–perfectly plastic solid with the von Mises yield surface ‖τ̂‖ ≤ √(2/3)·σ_Y.

    ``yield_stress`` (Pa): σ_Y, the stress at which clay yields in uniaxial compression or tension
    (a block of height h stands under its own weight while ρ g h < σ_Y).
    """

    model: Literal["clay"] = "clay"
    yield_stress: PositiveFloat = 2000.0

    def make_projection(self):
        import taichi as ti

        i_yield = self.parameter_index("yield_stress")

        @ti.func
        def von_mises_projection(sigma, jp, mu, lam, params):
            """Radial return of the deviatoric log strain onto ‖ε̂‖ = √(2/3)·σ_Y / (2μ)."""
            eps = ti.log(ti.max(sigma, SIGMA_MIN))
            eps_hat = eps - eps.sum() / 3.0
            norm = ti.sqrt(eps_hat.dot(eps_hat) + DEVIATOR_EPS)
            d_gamma = norm - ti.sqrt(2.0 / 3.0) * params[i_yield] / (2.0 * mu)
            return eps - ti.max(d_gamma, 0.0) / norm * eps_hat, jp

        return von_mises_projection
