"""Scene configuration: a strict pydantic model loaded from TOML, with defaults that run.

Every field carries its unit in the docstring; relations between fields (soil inside the
container, time-step stability) are checked once here, so a bad scene fails with a message
naming the field instead of diverging a hundred steps later.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from celebi.config_io import format_validation_error, read_toml
from celebi.errors import ConfigError

PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Vec3 = tuple[float, float, float]

SCENES_DIR = Path(__file__).parent / "scenes"
DEFAULT_SCENE = SCENES_DIR / "default.toml"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_default=True, frozen=True)


class ContainerConfig(_Strict):
    """Static box: floor at z = 0, walls at x = 0, x = size[0], y = 0, y = size[1].

    ``size`` (m) is also the simulation domain; particles are kept below ``size[2]``.
    ``boundary``: "sticky" (soil touching a wall stops), "slip" (only the normal component is
    removed) or "friction" (Coulomb friction with coefficient ``friction``).
    """

    size: Vec3 = (0.24, 0.12, 0.12)
    boundary: Literal["sticky", "slip", "friction"] = "friction"
    friction: NonNegFloat = 0.5

    @model_validator(mode="after")
    def _positive(self) -> ContainerConfig:
        if min(self.size) <= 0:
            raise ValueError(f"container.size must be > 0 m on every axis, got {self.size}")
        return self


class SoilConfig(_Strict):
    """Initial soil: the box [box_min, box_max] (m) filled on a jittered lattice.

    ``particles_per_cell`` particles per grid cell of volume dx³ (lattice spacing
    dx / ppc^(1/3)); ``jitter`` is the fraction of the spacing each particle is moved at random;
    ``seed`` fixes that jitter. A measured surface can replace the box: pass particles from
    `celebi.perception` reconstruction to ``Simulator.reset``.

    ``settle_steps``: control steps the soil is simulated alone (tool parked above the
    container) before it is used, after which its velocities are zeroed. Sampled particles are
    unstressed (F = I), so under gravity they sag and jitter for the first ~0.1–0.2 s; settled
    soil is an equilibrium, which makes "at rest" (and so free-air skipping) exact. 0 keeps the
    sampled state, e.g. for a column released at t = 0.
    """

    box_min: Vec3 = (0.0, 0.0, 0.0)
    box_max: Vec3 = (0.24, 0.12, 0.05)
    particles_per_cell: Annotated[int, Field(ge=1, le=64)] = 4
    jitter: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    seed: Annotated[int, Field(ge=0)] = 0
    settle_steps: Annotated[int, Field(ge=0, le=10000)] = 25


class GridConfig(_Strict):
    """Background grid spacing ``dx`` (m)."""

    dx: PositiveFloat = 0.01


class MaterialConfig(_Strict):
    """Drucker–Prager sand with St. Venant–Kirchhoff energy on Hencky strain.

    ``youngs_modulus`` (Pa), ``poisson_ratio`` (-), ``friction_angle_deg`` (°),
    ``cohesion`` (Pa, 0 for dry sand), ``density`` (kg/m³).
    """

    youngs_modulus: PositiveFloat = 1.2e5
    poisson_ratio: Annotated[float, Field(ge=0.0, lt=0.49)] = 0.2
    friction_angle_deg: Annotated[float, Field(gt=0.0, le=70.0)] = 30.0
    cohesion: NonNegFloat = 0.0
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


class ToolConfig(_Strict):
    """Rigid shovel and its initial pose.

    Tool frame: origin at the centre of the blade's tip edge; x is the normal of the blade's
    front (scooping) face, y runs along the blade's width, z from the tip toward the handle.
    The blade is a plate ``blade_width`` (y) × ``blade_length`` (z) × ``thickness`` (x) behind
    the front face (x ∈ [-thickness, 0]); two side plates and a back plate of height
    ``wall_height`` stand on the front face. ``position`` (m, container frame) and ``rotvec``
    (rad, tool axes in the container frame) give the initial pose; the default parks the tool
    above the soil. ``friction``: Coulomb coefficient soil–tool. ``contact_skin``: grid nodes
    closer to the tool than this fraction of dx count as touching it (thin plates would fall
    between grid nodes otherwise); the contact then fades out over as much again.
    """

    blade_width: PositiveFloat = 0.06
    blade_length: PositiveFloat = 0.08
    thickness: PositiveFloat = 0.004
    wall_height: NonNegFloat = 0.02
    position: Vec3 = (0.04, 0.06, 0.08)
    rotvec: Vec3 = (0.0, 0.0, 0.0)
    friction: NonNegFloat = 0.5
    contact_skin: Annotated[float, Field(ge=0.0, le=1.5)] = 0.5


class TimeConfig(_Strict):
    """Control step ``dt`` (s), split into ``substeps`` MPM substeps; ``gravity`` (m/s²) along −z."""

    dt: PositiveFloat = 0.01
    substeps: Annotated[int, Field(ge=1, le=1000)] = 20
    gravity: NonNegFloat = 9.81

    @property
    def dt_sub(self) -> float:
        return self.dt / self.substeps


class SolverConfig(_Strict):
    """Numerical options.

    ``checkpoint_every``: keep the particle state at the start of every K-th simulated step
    only; the backward pass re-runs the K−1 steps in between (memory ÷ K for ~(K−1)/K of a
    forward pass more).

    ``replay_window``: how many substeps the backward pass keeps at once (state, SVD and grid).
    A step with more substeps is replayed in windows: peak memory stays that of the window, and
    each window but the last costs one more run of its substeps (with 2 windows a backward pass
    does about half a forward step more per step).

    ``free_air_skip``: a step whose tool stays farther than ``free_air_margin_cells`` cells
    from every particle while all particles move slower than ``rest_speed`` (m/s) moves only the
    tool; the soil is left exactly as it was (its Jacobian is the identity). ``max_cfl``: the
    largest allowed p-wave Courant number c·dt_sub/dx. ``max_speed``: a particle faster than
    this (m/s) means the simulation diverged.
    """

    checkpoint_every: Annotated[int, Field(ge=1, le=1000)] = 1
    replay_window: Annotated[int, Field(ge=1, le=1000)] = 20
    free_air_skip: bool = True
    free_air_margin_cells: Annotated[float, Field(ge=1.0)] = 3.0
    rest_speed: NonNegFloat = 1e-2
    max_cfl: Annotated[float, Field(gt=0.0, le=1.0)] = 0.6
    max_speed: PositiveFloat = 50.0


class SceneConfig(_Strict):
    """Everything a simulation needs, in the container frame (x along the length, z up)."""

    container: ContainerConfig = ContainerConfig()
    soil: SoilConfig = SoilConfig()
    grid: GridConfig = GridConfig()
    material: MaterialConfig = MaterialConfig()
    tool: ToolConfig = ToolConfig()
    time: TimeConfig = TimeConfig()
    solver: SolverConfig = SolverConfig()

    @model_validator(mode="after")
    def _consistent(self) -> SceneConfig:
        size, dx = self.container.size, self.grid.dx
        for axis, name in enumerate("xyz"):
            lo, hi = self.soil.box_min[axis], self.soil.box_max[axis]
            if not (0.0 <= lo < hi <= size[axis]):
                raise ValueError(
                    f"soil box along {name} must satisfy 0 <= box_min < box_max <= container.size "
                    f"({size[axis]} m), got [{lo}, {hi}]"
                )
            if size[axis] / dx < 4:
                raise ValueError(f"grid.dx = {dx} m leaves fewer than 4 cells along {name} of the container")
        cfl = self.material.p_wave_speed * self.time.dt_sub / dx
        if cfl > self.solver.max_cfl:
            raise ValueError(
                f"time step too large for the material: c·dt_sub/dx = {cfl:.3f} > solver.max_cfl = "
                f"{self.solver.max_cfl} (c = {self.material.p_wave_speed:.2f} m/s from youngs_modulus, "
                f"poisson_ratio, density); raise time.substeps, lower time.dt or material.youngs_modulus"
            )
        return self

    @property
    def lattice_spacing(self) -> float:
        """Initial distance (m) between neighbouring particles."""
        return self.grid.dx / self.soil.particles_per_cell ** (1.0 / 3.0)

    @property
    def particle_volume(self) -> float:
        """Rest volume (m³) each particle stands for."""
        return self.lattice_spacing**3


def scene_from_dict(data: dict) -> SceneConfig:
    """Validate a nested dict (as read from TOML) into a `SceneConfig`, raising `ConfigError`."""
    try:
        return SceneConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, "scene")) from None


def load_scene(path: str | Path | None = None) -> SceneConfig:
    """Load a scene TOML file (the packaged default scene when ``path`` is None)."""
    return scene_from_dict(read_toml(path if path is not None else DEFAULT_SCENE, "scene"))


def with_overrides(scene: SceneConfig, **sections: dict) -> SceneConfig:
    """A copy of ``scene`` with fields of some sections replaced, re-validated as a whole.

    Example: ``with_overrides(scene, material={"friction_angle_deg": 40.0})``.
    """
    data = scene.model_dump()
    for section, values in sections.items():
        if section not in data:
            raise ConfigError(f"unknown scene section {section!r}; sections are {sorted(data)}")
        data[section] = {**data[section], **values}
    return scene_from_dict(data)
