"""A task: where the soil starts, which skill shapes it, and the height map it should end as.

A task is a TOML file plus .npy arrays beside it (``celebi/tasks/data``):

- excavation tasks start from the scene's flat soil box; their target is the simulated height
  map of a demonstration Θ* (recorded in the file);
- levelling task k starts from the particles excavation task k's demonstration left behind, and
  its target is the flat surface at that state's mean height (the same soil, levelled).

The file also fixes the height-map grid and settings, the reference level of the features and
the feature settings, so every rollout of a task is measured the same way.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from celebi.cell import Cell, load_cell
from celebi.config_io import ConfigModel, read_toml, validate_config
from celebi.errors import ConfigError
from celebi.features import (
    ExcavationFeatures,
    FeatureConfig,
    LevellingFeatures,
    excavation_features,
    levelling_features,
)
from celebi.perception import HeightMapGrid, SoilSurface, l1_loss
from celebi.perception.smoothing import RELIEF_M, SMOOTHING_M
from celebi.skills import Skill, default_skill_config, load_skill_config, make_skill

DATA_DIR = Path(__file__).parent / "data"
TaskKind = Literal["excavate", "level"]
#: how many samplings of the soil a generated excavation target is the mean over
TARGET_SAMPLINGS = 8
#: the environment seed of a target's re-samplings (apart from the experiments' and the causal maps')
TARGET_SEED = 20_000


class GridSpec(ConfigModel):
    origin_m: Annotated[list[float], Field(min_length=2, max_length=2)]
    cell_size_m: Annotated[float, Field(gt=0.0)]
    shape: Annotated[list[int], Field(min_length=2, max_length=2)]

    def grid(self) -> HeightMapGrid:
        return HeightMapGrid(tuple(self.origin_m), self.cell_size_m, tuple(self.shape))

    @classmethod
    def of(cls, grid: HeightMapGrid) -> GridSpec:
        return cls(origin_m=list(grid.origin), cell_size_m=grid.cell_size, shape=list(grid.shape))


class HeightMapSpec(ConfigModel):
    """How the task reads soil from particles: the settings of `SoilSurface` (see there).

    ``spacing_m``: the particle spacing the surface's kernel is scaled to (None: the task scene's
    lattice spacing); ``kernel_spacings``: the kernel's width in spacings; ``smoothing_m`` and
    ``relief_m``: the edge-preserving smoothing of its heights (0: none).
    """

    spacing_m: Annotated[float, Field(gt=0.0)] | None = None
    kernel_spacings: Annotated[float, Field(gt=0.0, le=4.0)] = 1.0
    smoothing_m: Annotated[float, Field(ge=0.0, le=0.05)] = SMOOTHING_M
    relief_m: Annotated[float, Field(gt=0.0, le=0.05)] = RELIEF_M


class TaskSpec(ConfigModel):
    """The TOML form of a task; paths are relative to the task file."""

    name: str
    kind: TaskKind
    description: str
    scene: str = "default"
    skill_config: str | None = None
    demonstration: list[float] | None = None
    initial_particles: str | None = None
    particle_volume_m3: Annotated[float, Field(gt=0.0)] | None = None
    source_task: str | None = None
    target: str
    target_samplings: Annotated[int, Field(ge=1, le=64)] = 1
    reference_m: float
    grid: GridSpec
    height_map: HeightMapSpec = HeightMapSpec()
    features: FeatureConfig = FeatureConfig()


class Task:
    """A loaded task: its spec plus the arrays and objects derived from it."""

    def __init__(self, spec: TaskSpec, root: Path) -> None:
        self.spec = spec
        self.root = Path(root)

    # --- loading ---------------------------------------------------------------------------
    @classmethod
    def load(cls, name_or_path: str | Path) -> Task:
        """A packaged task by name (``excavate-1`` … ``level-4``) or a task TOML file by path."""
        path = Path(name_or_path)
        if path.suffix != ".toml":
            path = DATA_DIR / f"{name_or_path}.toml"
            if not path.is_file():
                known = ", ".join(list_tasks())
                raise ConfigError(f"unknown task {str(name_or_path)!r}; known tasks: {known}")
        spec = validate_config(TaskSpec, read_toml(path, "task"), f"task file {path}")
        return cls(spec, path.parent)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def kind(self) -> TaskKind:
        return self.spec.kind

    def _array(self, rel: str, what: str) -> np.ndarray:
        path = self.root / rel
        if not path.is_file():
            raise ConfigError(f"task {self.name}: {what} file {path} is missing (`celebi tasks generate`)")
        return np.load(path)

    # --- derived objects -------------------------------------------------------------------
    @cached_property
    def grid(self) -> HeightMapGrid:
        return self.spec.grid.grid()

    @cached_property
    def target(self) -> np.ndarray:
        return self.grid.check(self._array(self.spec.target, "target height map"), f"{self.name} target")

    def n_particles(self, scene) -> int:
        """Particles of the task's start soil: its own, or ``scene``'s soil box sampled."""
        if self.initial_particles is not None:
            return len(self.initial_particles)
        from celebi.sim.sampling import sample_box

        soil = scene.soil
        return len(sample_box(soil.box_min, soil.box_max, scene.lattice_spacing, soil.jitter, soil.seed)[0])

    @cached_property
    def initial_particles(self) -> np.ndarray | None:
        """(N, 3) start positions, or None for the scene's own soil box."""
        if self.spec.initial_particles is None:
            return None
        return self._array(self.spec.initial_particles, "initial particles").astype(np.float64)

    @cached_property
    def cell(self) -> Cell:
        """The cell the task's scene simulates."""
        from celebi.sim.config import load_scene  # the scene names its cell

        return load_cell(load_scene(self.scene_path()).cell)

    @cached_property
    def skill(self) -> Skill:
        """The task's skill, placed in the task's cell."""
        if self.spec.skill_config is None:
            return make_skill(default_skill_config(self.kind), self.cell)
        config = load_skill_config(self.root / self.spec.skill_config)
        if config.skill != self.kind:
            raise ConfigError(f"task {self.name} is a {self.kind} task; its skill_config is {config.skill!r}")
        return make_skill(config, self.cell)

    @cached_property
    def height_map(self) -> SoilSurface:
        """The surface of the task's soil on its grid: what every rollout of the task is read with."""
        hm, scene = self.spec.height_map, None
        if hm.spacing_m is None or self.spec.particle_volume_m3 is None:
            from celebi.sim.config import load_scene  # the scene's spacing, when the file does not fix it

            scene = load_scene(self.scene_path())
        size = self.cell.container.size
        return SoilSurface(
            self.grid, hm.spacing_m if hm.spacing_m is not None else scene.lattice_spacing,
            kernel_spacings=hm.kernel_spacings, smoothing_m=hm.smoothing_m, relief_m=hm.relief_m,
            particle_volume_m3=(self.spec.particle_volume_m3 if self.spec.particle_volume_m3 is not None
                                else scene.particle_volume),
            bounds_m=(0.0, float(size[0]), 0.0, float(size[1])))

    def read_on(self, scene) -> Task:
        """This task with its soil read at ``scene``'s sampling (lattice spacing, particle volume): the
        closed loop's model simulates the task's cell at a resolution of its own."""
        hm = self.spec.height_map.model_copy(update={"spacing_m": scene.lattice_spacing})
        spec = self.spec.model_copy(update={"particle_volume_m3": scene.particle_volume, "height_map": hm})
        return Task(spec, self.root)

    def target_draws(self) -> list:
        """The draws the target is the mean height map of (`celebi.tasks.rollout.expected_rollout`):
        the task's own start (None), then ``target_samplings − 1`` re-samplings of the same soil."""
        from celebi.tasks.environment import EnvironmentNoise, EnvironmentSample

        sampling_only = EnvironmentNoise(surface_amplitude_m=0.0, tool_offset_m=0.0)
        return [None] + [EnvironmentSample(TARGET_SEED, sampling_only, draw)
                         for draw in range(1, self.spec.target_samplings)]

    def scene_path(self) -> Path:
        """The scene TOML: a packaged scene name (``default``) or a path relative to the task."""
        from celebi.sim.config import SCENES_DIR  # the simulator is needed only to run a task

        candidate = self.root / self.spec.scene
        return candidate if candidate.suffix == ".toml" else SCENES_DIR / f"{self.spec.scene}.toml"

    # --- measuring -------------------------------------------------------------------------
    def features(self, heights: np.ndarray) -> ExcavationFeatures | LevellingFeatures:
        """Λe for an excavation task, Λl for a levelling task, against the task's reference level."""
        if self.kind == "excavate":
            return excavation_features(heights, self.grid, self.spec.reference_m, self.spec.features)
        return levelling_features(heights, self.grid, self.spec.reference_m, self.spec.features)

    def target_features(self) -> ExcavationFeatures | LevellingFeatures:
        return self.features(self.target)

    def loss(self, heights: np.ndarray) -> tuple[float, np.ndarray]:
        """Mean L1 (m) against the target, and dL/dh."""
        return l1_loss(heights, self.target)


def list_tasks(data_dir: Path = DATA_DIR) -> list[str]:
    """Names of the task files in ``data_dir`` (TOMLs with a task ``kind``; a generated folder also
    holds the scene and skill files its tasks name), excavation tasks first."""
    kinds = TaskKind.__args__
    names = sorted(p.stem for p in Path(data_dir).glob("*.toml") if read_toml(p, "task").get("kind") in kinds)
    return sorted(names, key=lambda n: (not n.startswith("excavate"), n))
