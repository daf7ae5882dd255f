"""Scene configuration: a strict pydantic model loaded from TOML, with defaults that run.

A scene simulates one cell (`celebi.cell`, named by the scene's ``cell`` key, default
``"default"``): the container's size and wall friction and the shovel's geometry come from it.
A scene may override any of those fields in its own ``[container]`` / ``[tool]`` tables (the
scene's value wins; meant for small test and study scenes), and without a soil box the soil
fills the container's floor to ``soil.depth``.

Every field carries its unit in the docstring; relations between fields (soil inside the
container, time-step stability) are checked once here, so a bad scene fails with a message
naming the field instead of diverging a hundred steps later.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, SerializeAsAny, field_validator, model_validator

from celebi.cell import DEFAULT_CELL, SHOVEL_GEOMETRY, cell_path, load_cell
from celebi.config_io import (
    ConfigModel,
    NonNegFloat,
    PositiveFloat,
    PositiveVec3,
    Vec3,
    deep_merge,
    read_toml,
    validate_config,
)
from celebi.errors import ConfigError
from celebi.sim.materials import Material, Sand, material_from_config

SCENES_DIR = Path(__file__).parent / "scenes"
DEFAULT_SCENE = SCENES_DIR / "default.toml"
DEFAULT_SOIL_DEPTH = 0.05  # m, when a scene gives neither soil.depth nor a soil box


class SimContainerConfig(ConfigModel):
    """Static box: floor at z = 0, walls at x = 0, x = size[0], y = 0, y = size[1].

    ``size`` (m) is also the simulation domain; particles are kept below ``size[2]``.
    ``boundary``: "sticky" (soil touching a wall stops), "slip" (only the normal component is
    removed) or "friction" (Coulomb friction with coefficient ``friction`` on the walls and the lid,
    ``floor_friction`` on the floor; None: the walls' value, so that changing ``friction`` moves
    both). ``size``, ``friction`` and ``floor_friction`` come from the cell unless the scene sets
    them. The coefficients are run-time parameters with gradients (`Simulator.set_friction`,
    `SimGradients.friction`): changing them compiles nothing.
    """

    size: PositiveVec3
    boundary: Literal["sticky", "slip", "friction"] = "friction"
    friction: NonNegFloat
    floor_friction: NonNegFloat | None = None

    @property
    def floor_coefficient(self) -> float:
        """The floor's Coulomb coefficient: ``floor_friction``, or the walls' where it is None."""
        return self.friction if self.floor_friction is None else self.floor_friction


class SoilConfig(ConfigModel):
    """Initial soil: the box [box_min, box_max] (m) filled on a jittered lattice.

    ``depth`` (m) instead of a box: the soil fills the container's whole floor to that depth
    (give one or the other; a scene with neither gets 5 cm).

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
    box_max: Vec3
    depth: PositiveFloat | None = Field(None, exclude=True)  # an input only: loading turns it into the box
    particles_per_cell: Annotated[int, Field(ge=1, le=64)] = 4
    jitter: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    seed: Annotated[int, Field(ge=0)] = 0
    settle_steps: Annotated[int, Field(ge=0, le=10000)] = 25


class GridConfig(ConfigModel):
    """Background grid spacing ``dx`` (m)."""

    dx: PositiveFloat = 0.01


class ToolConfig(ConfigModel):
    """Rigid shovel and its initial pose.

    The geometry (``blade_width``, ``blade_length``, ``thickness``, ``wall_height``, metres, in
    the tool frame) is the cell's shovel (`celebi.cell.ShovelConfig`, where the frame is
    described) unless the scene sets it. ``position`` (m, container frame) and ``rotvec``
    (rad, tool axes in the container frame) give the initial pose; the default parks the tool
    above the soil. ``friction``: Coulomb coefficient soil–tool. ``contact_skin``: grid nodes
    closer to the tool than this fraction of dx count as touching it (thin plates would fall
    between grid nodes otherwise); the contact then fades out over as much again.
    """

    blade_width: PositiveFloat
    blade_length: PositiveFloat
    thickness: PositiveFloat
    wall_height: NonNegFloat
    position: Vec3 = (0.04, 0.06, 0.08)
    rotvec: Vec3 = (0.0, 0.0, 0.0)
    friction: NonNegFloat = 0.5
    contact_skin: Annotated[float, Field(ge=0.0, le=1.5)] = 0.5


class TimeConfig(ConfigModel):
    """Control step ``dt`` (s), split into ``substeps`` MPM substeps; ``gravity`` (m/s²) along −z."""

    dt: PositiveFloat = 0.01
    substeps: Annotated[int, Field(ge=1, le=1000)] = 20
    gravity: NonNegFloat = 9.81

    @property
    def dt_sub(self) -> float:
        return self.dt / self.substeps


class SolverConfig(ConfigModel):
    """Numerical options.

    ``checkpoint_every``: keep the particle state at the start of every K-th simulated step
    only; the backward pass re-runs the K−1 steps in between (memory ÷ K for ~(K−1)/K of a
    forward pass more).

    ``replay_window``: how many substeps the backward pass keeps at once (state, SVD and grid).
    A step with more substeps is replayed in windows: peak memory stays that of the window, and
    each window but the last costs one more run of its substeps (with 2 windows a backward pass
    does about half a forward step more per step).

    ``tape_memory_mb``: memory for time. A recorded run keeps its last simulated steps whole on a
    tape of at most this many MB (every substep's replay slots, about 55 numbers per particle and
    7 per grid node: 32 MB a step for the default scene in float32; per environment in a batch), so
    the backward pass replays
    only the steps before them; a run that fits back-propagates without any replay (about a third
    less time). Allocated by the first recorded run that needs it and held until the simulator
    is closed; forward-only runs never allocate it. 0: no tape, the least memory.

    ``free_air_skip``: a step whose tool stays farther than ``free_air_margin_cells`` cells
    from every particle while all particles move slower than ``rest_speed`` (m/s) moves only the
    tool; the soil is left exactly as it was (its Jacobian is the identity). ``sleep``: particles
    that stayed slower than ``rest_speed`` through a simulated step, with the tool beyond that
    margin plus ``sleep_margin_cells`` cells and no faster particle sharing a grid node, sleep
    (frozen, their share of the grid scattered once per step) until that changes; compiled in
    only when on. The extra margin trades speed for accuracy: soil beside the blade heaves slower
    than ``rest_speed`` and would be frozen (docs/simulator.md measures the trade). ``max_cfl``: the
    largest allowed p-wave Courant number c·dt_sub/dx. ``max_speed``: a particle faster than
    this (m/s) means the simulation diverged.
    """

    checkpoint_every: Annotated[int, Field(ge=1, le=1000)] = 1
    replay_window: Annotated[int, Field(ge=1, le=1000)] = 20
    tape_memory_mb: NonNegFloat = 1024.0
    free_air_skip: bool = True
    free_air_margin_cells: Annotated[float, Field(ge=1.0)] = 3.0
    sleep: bool = False
    sleep_margin_cells: Annotated[float, Field(ge=0.0)] = 0.0
    rest_speed: NonNegFloat = 1e-2
    max_cfl: Annotated[float, Field(gt=0.0, le=1.0)] = 0.6
    max_speed: PositiveFloat = 50.0


class SceneConfig(ConfigModel):
    """Everything a simulation needs, in the container frame (x along the length, z up).

    ``cell``: the cell simulated, a packaged name or a cell TOML path (`celebi.cell.load_cell`).
    ``material``: one of `celebi.sim.materials` (``model = "sand"`` by default, or ``"clay"``,
    ``"elastic"``), with that model's fields.
    """

    cell: str = DEFAULT_CELL
    container: SimContainerConfig
    soil: SoilConfig
    grid: GridConfig = GridConfig()
    material: SerializeAsAny[Material] = Sand()
    tool: ToolConfig
    time: TimeConfig = TimeConfig()
    solver: SolverConfig = SolverConfig()

    @field_validator("material", mode="wrap")
    @classmethod
    def _material(cls, value: Any, handler: Any) -> Material:
        """The material model the table's ``model`` names (sand by default), with its own fields."""
        return material_from_config(value)

    @model_validator(mode="before")
    @classmethod
    def _from_cell(cls, data: Any) -> Any:
        """Fill the container and shovel fields the scene leaves out from its cell, and the soil box."""
        if not isinstance(data, dict):
            return data
        cell = load_cell(data.get("cell", DEFAULT_CELL))
        container = _fill(data.get("container"), size=cell.container.size, friction=cell.container.friction,
                          floor_friction=cell.container.floor_friction)
        tool = _fill(data.get("tool"), **{k: getattr(cell.shovel, k) for k in SHOVEL_GEOMETRY})
        return {**data, "container": container, "tool": tool, "soil": _soil_box(data.get("soil"), container)}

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


def _fill(section: Any, **from_cell: Any) -> Any:
    """A scene table with the cell's values under the scene's own (a model instance is kept as is)."""
    if section is None:
        return from_cell
    return {**from_cell, **section} if isinstance(section, dict) else section


def _soil_box(soil: Any, container: Any) -> Any:
    """The soil table with ``depth`` (or nothing) turned into a box over the container's floor."""
    soil = {} if soil is None else soil
    if not isinstance(soil, dict):
        return soil
    has_box = "box_min" in soil or "box_max" in soil
    if has_box and "depth" in soil:
        raise ValueError("soil: give depth (the soil fills the container's floor) or box_min/box_max, "
                         "not both")
    if has_box:
        return soil
    size = container.size if isinstance(container, BaseModel) else container.get("size")
    try:
        length, width = float(size[0]), float(size[1])
    except (TypeError, ValueError, IndexError):
        return soil  # the container's own validation reports the bad size
    rest = {k: v for k, v in soil.items() if k != "depth"}
    depth = soil.get("depth", DEFAULT_SOIL_DEPTH)
    return {**rest, "box_min": (0.0, 0.0, 0.0), "box_max": (length, width, depth)}


def scene_from_dict(data: dict) -> SceneConfig:
    """Validate a nested dict (as read from TOML) into a `SceneConfig`, raising `ConfigError`.

    A relative ``cell`` path is taken relative to the working directory (`load_scene` takes it
    relative to the scene file).
    """
    return validate_config(SceneConfig, data, "scene")


def load_scene(path: str | Path | None = None) -> SceneConfig:
    """Load a scene TOML file (the packaged default scene when ``path`` is None)."""
    path = Path(path) if path is not None else DEFAULT_SCENE
    data = read_toml(path, "scene")
    if isinstance(data.get("cell"), str) and data["cell"].endswith(".toml"):
        data["cell"] = str(cell_path(data["cell"], path.parent).resolve())
    return validate_config(SceneConfig, data, f"scene ({path})")


def with_cell_soil(scene: SceneConfig, cell, overrides: dict[str, dict] | None = None) -> SceneConfig:
    """``scene`` with the soil ``cell``'s calibration identified (its ``[soil]``,
    `celebi.cell.IdentifiedSoil`) over the scene's own, then ``overrides`` (`with_overrides`
    sections) over both: the model of that cell's soil."""
    return with_overrides(scene, **deep_merge(cell.soil.scene_overrides(), overrides or {}))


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
