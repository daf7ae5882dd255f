"""What every material shares: elasticity (E, ν), density, and the two Taichi functions it provides.

A material is a strict config model (its fields are the scene's ``[material]`` table, selected by
``model``) that also builds the Taichi functions the substep compiles in. The simulator never
branches on material names: the chosen material's functions are inlined into the kernels.

Every material works on the principal values of the trial deformation gradient, in Hencky (log)
strain ``eps = ln σ``, and provides

- ``projection(sigma, jp, mu, lam, params) -> (eps_new, jp_new)``: the plastic return map from
  the trial singular values ``sigma`` to the elastic log strain that remains, and the new value of
  the particle's scalar plastic state ``jp`` (a material without one returns it unchanged);
- ``principal_stress(eps, mu, lam, params) -> d``: the principal Kirchhoff stress ∂ψ/∂ε_i of the
  elastic energy ψ(ε), so that τ = U diag(d) Uᵀ. Every isotropic hyperelastic energy has this
  form; the default is St. Venant–Kirchhoff on Hencky strain, ψ = μ‖ε‖² + (λ/2)(tr ε)².

``(mu, lam)`` are the Lamé parameters computed in the kernel from E and ν (so that their gradients
flow). ``params`` is the vector of every parameter's kernel value, in the order of
`Material.parameter_names`: the material reads its own as ``params[self.parameter_index(name)]``.
The functions are pure (they read nothing else), so the kernels can hand each particle its own
copy of the parameters when Taichi derives their adjoint: a gradient accumulated into one shared
copy would make every thread contend for it. Reverse-mode gradients with respect to all
parameters are derived by Taichi from these functions. Write branches with ``ti.select`` and
guard every denominator: Taichi's derived adjoint evaluates both sides of a branch.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import Field

from celebi.config_io import ConfigModel, PositiveFloat

SIGMA_MIN = 0.05  # floor on singular values before the log: ln(0.05) ≈ -3, far beyond any elastic range
DEVIATOR_EPS = 1e-12  # η in ‖ε̂‖ = sqrt(ε̂·ε̂ + η): keeps d‖ε̂‖ finite under pure volumetric strain
YOUNGS, POISSON, DENSITY = 0, 1, 2  # indices of the shared parameters in the kernel's parameter field


class Material(ConfigModel):
    """Base of every material: ``youngs_modulus`` (Pa), ``poisson_ratio`` (-), ``density`` (kg/m³).

    A subclass adds ``model: Literal["<name>"] = "<name>"`` (the scene's selector), its own fields
    (floats, in the units a user writes; override `kernel_value` where the kernel wants others,
    e.g. radians), and overrides `make_projection` and, if its energy is not St. Venant–Kirchhoff
    on Hencky strain, `make_principal_stress`. Register it with
    `celebi.sim.materials.register_material` so that scenes can select it.
    """

    youngs_modulus: PositiveFloat = 1.2e5
    poisson_ratio: Annotated[float, Field(ge=0.0, lt=0.49)] = 0.2
    density: PositiveFloat = 1500.0

    @property
    def lame(self) -> tuple[float, float]:
        """(μ, λ) in Pa."""
        E, nu = self.youngs_modulus, self.poisson_ratio
        return E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))

    @property
    def p_wave_speed(self) -> float:
        """Speed (m/s) of compression waves, which bounds the stable substep."""
        mu, lam = self.lame
        return math.sqrt((lam + 2 * mu) / self.density)

    # ------------------------------------------------------------------ parameters in the kernel

    @classmethod
    def parameter_names(cls) -> tuple[str, ...]:
        """Differentiable parameters in kernel order: E, ν, ρ, then the material's own fields."""
        own = tuple(n for n in cls.model_fields if n not in Material.model_fields and n != "model")
        return ("youngs_modulus", "poisson_ratio", "density", *own)

    @classmethod
    def parameter_index(cls, name: str) -> int:
        """Index of parameter ``name`` in the kernel's parameter field (for `make_projection`)."""
        return cls.parameter_names().index(name)

    def kernel_value(self, name: str) -> tuple[float, float]:
        """(value the kernel uses, d value / d field) for parameter ``name``: the field itself here."""
        return float(getattr(self, name)), 1.0

    def kernel_values(self) -> list[tuple[float, float]]:
        return [self.kernel_value(n) for n in self.parameter_names()]

    # ------------------------------------------------------------------ the Taichi functions

    def make_projection(self):
        """``projection(sigma, jp, mu, lam, params) -> (eps_new, jp_new)``; here none: purely elastic."""
        import taichi as ti

        @ti.func
        def elastic(sigma, jp, mu, lam, params):
            return ti.log(ti.max(sigma, SIGMA_MIN)), jp

        return elastic

    def make_principal_stress(self):
        """``principal_stress(eps, mu, lam, params) -> d``: St. Venant–Kirchhoff on Hencky strain,
        2μ ε + λ tr ε.

        (τ = U diag(d) Uᵀ equals P Fᵀ with the usual P = U diag(2μ ε/σ + λ tr ε/σ) Vᵀ, without the
        1/σ factors.)
        """
        import taichi as ti

        @ti.func
        def hencky_stvk(eps, mu, lam, params):
            return 2.0 * mu * eps + lam * eps.sum()

        return hencky_stvk
