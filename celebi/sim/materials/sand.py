"""Drucker–Prager sand on Hencky (log) strain, after Klar et al. 2016 with the volume correction
of Tampubolon et al. 2017, extended with cohesion (the cone's apex moves into tension).

The particle's plastic state ``jp`` is the log-volume gained in tension beyond the apex (volume
correction): it is added to the trace of the next trial strain.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field

from celebi.config_io import NonNegFloat
from celebi.sim.materials.base import DEVIATOR_EPS, SIGMA_MIN, Material


class Sand(Material):
    """Granular soil: Drucker–Prager plasticity on St. Venant–Kirchhoff elasticity in Hencky strain.

    ``friction_angle_deg`` (°): the internal friction angle φ; ``cohesion`` (Pa, 0 for dry sand).
    """

    model: Literal["sand"] = "sand"
    friction_angle_deg: Annotated[float, Field(gt=0.0, le=70.0)] = 30.0
    cohesion: NonNegFloat = 0.0

    def kernel_value(self, name: str) -> tuple[float, float]:
        if name == "friction_angle_deg":  # the kernel works in radians
            return math.radians(self.friction_angle_deg), math.pi / 180.0
        return super().kernel_value(name)

    def make_projection(self):
        import taichi as ti

        i_phi, i_c = self.parameter_index("friction_angle_deg"), self.parameter_index("cohesion")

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
        def sand_projection(sigma, jp, mu, lam, params):
            """Cases: tension beyond the apex → project to the apex and store the excess in jp; inside
            the cone → elastic; outside → radial return of the deviatoric part (Δγ > 0)."""
            phi, cohesion = params[i_phi], params[i_c]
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

        return sand_projection
