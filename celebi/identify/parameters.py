"""The soil parameters identification can fit, how each is set on a simulator and read off its gradient.

Each parameter lives in physical units (degrees, Pa, kg/m³, a Coulomb coefficient) between bounds
``[lo, hi]``; the fit works in **normalised units** z = 2 (p − lo) / (hi − lo) − 1 ∈ [−1, 1], so
that one step size, one prior width and one profile spacing mean the same for a friction angle
and a Young's modulus. A prior is a Gaussian in z around the model's starting value (the scene's
own, a guess the data may overrule), of width ``prior_sigma``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from celebi.errors import ConfigError

Kind = Literal["material", "friction"]


@dataclass(frozen=True)
class ParameterKind:
    """Where a parameter lives on the simulator: a material field (``key``, `Simulator.set_material`,
    `SimGradients.material`) or a Coulomb coefficient (`Simulator.set_friction`,
    `SimGradients.friction`). ``bounds``: the default search range, physical units ``unit``."""

    name: str
    kind: Kind
    key: str
    unit: str
    bounds: tuple[float, float]
    doc: str


#: every parameter a fit may name
PARAMETERS: dict[str, ParameterKind] = {p.name: p for p in (
    ParameterKind("friction_angle_deg", "material", "friction_angle_deg", "deg", (20.0, 45.0),
                  "sand's Drucker–Prager friction angle φ"),
    ParameterKind("tool_friction", "friction", "tool", "-", (0.0, 1.0), "Coulomb coefficient soil–tool"),
    ParameterKind("wall_friction", "friction", "wall", "-", (0.0, 1.0), "Coulomb coefficient soil–wall"),
    ParameterKind("floor_friction", "friction", "floor", "-", (0.0, 1.0), "Coulomb coefficient soil–floor"),
    ParameterKind("youngs_modulus", "material", "youngs_modulus", "Pa", (6.0e4, 1.8e5),
                  "Young's modulus E (the upper bound is held under the scene's time-step limit)"),
    ParameterKind("density", "material", "density", "kg/m³", (1300.0, 1900.0),
                  "density ρ (with a kinematic tool it shows only through compaction)"),
)}

#: what a fit names when it is told nothing: the friction angle and the three frictions
DEFAULT_PARAMETERS = ("friction_angle_deg", "tool_friction", "wall_friction", "floor_friction")


def parameter(name: str) -> ParameterKind:
    if name not in PARAMETERS:
        raise ConfigError(f"unknown soil parameter {name!r}; identification fits {sorted(PARAMETERS)}")
    return PARAMETERS[name]


def current_values(sim) -> dict[str, float]:
    """Every parameter of `PARAMETERS` as ``sim`` holds it now (a material without a field is skipped)."""
    out, friction, material = {}, sim.friction, sim.scene.material
    for p in PARAMETERS.values():
        if p.kind == "friction":
            out[p.name] = float(friction[p.key])
        elif hasattr(material, p.key):
            out[p.name] = float(getattr(material, p.key))
    return out


def apply_values(sim, values: dict[str, float]) -> None:
    """Set the named parameters on ``sim`` (the next `reset` settles its soil under them)."""
    material = {parameter(n).key: float(v) for n, v in values.items() if parameter(n).kind == "material"}
    friction = {parameter(n).key: float(v) for n, v in values.items() if parameter(n).kind == "friction"}
    if material:
        missing = [k for k in material if k not in type(sim.scene.material).model_fields]
        if missing:
            raise ConfigError(f"the scene's material {sim.scene.material.model!r} has no {missing}: identify "
                              "those parameters on a sand scene")
        sim.set_material(material)
    if friction:
        sim.set_friction(**friction)


def gradient_of(grads, name: str) -> float:
    """dL/d(parameter) in physical units from a `SimGradients`."""
    p = parameter(name)
    table = grads.material if p.kind == "material" else grads.friction
    return float(table[p.key])
