"""Experiment profiles: which scene (resolution, material, time step) and skills a comparison runs on.

``default`` is the packaged tasks on the default scene. Any other profile (a TOML file in
``celebi/tasks/profiles`` or a path) gives only what differs from a packaged scene and the
packaged skills: ``[scene_overrides]`` laid over the base scene's TOML, ``[skill_overrides.excavate]``
and ``[skill_overrides.level]`` over the packaged skill defaults (table by table, as cell files
are laid over the default cell). Its eight tasks are generated at that profile the first time
they are needed (`celebi.tasks.generate.generate_tasks`, deterministic) into
``$CELEBI_CACHE/tasks/<profile>-<hash>``, with the merged scene and skill TOMLs beside them, never
over the packaged tasks. The hash covers the profile, the base files and the simulator's,
skills', features' and perception's source, so a change to any of them regenerates the tasks.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import tomli_w
from pydantic import Field

from celebi.config_io import ConfigModel, deep_merge, read_toml, validate_config
from celebi.errors import ConfigError
from celebi.tasks import DATA_DIR, Task, list_tasks
from celebi.tasks.sources import update_with_physics_sources

PROFILES_DIR = Path(__file__).parent / "profiles"
SKILLS = ("excavate", "level")


class Profile(ConfigModel):
    """A profile TOML: name, description, base scene, what differs from it and from the skills."""

    name: str
    description: str
    scene: str = Field("default", description="a packaged scene name")
    scene_overrides: dict = Field(default_factory=dict)
    skill_overrides: dict[str, dict] = Field(default_factory=dict)
    epochs: int = Field(20, ge=1, le=1000)
    samplings: int = Field(1, ge=1, le=64, description="environment draws per epoch (expected rollouts)")

    def model_post_init(self, _context) -> None:
        unknown = set(self.skill_overrides) - set(SKILLS)
        if unknown:
            raise ConfigError(f"profile {self.name}: skill_overrides may hold {', '.join(SKILLS)}, "
                              f"got {sorted(unknown)}")

    @property
    def is_default(self) -> bool:
        return not self.scene_overrides and not self.skill_overrides and self.scene == "default"

    def _base_scene(self) -> Path:
        from celebi.sim.config import SCENES_DIR

        path = SCENES_DIR / f"{self.scene}.toml"
        if not path.is_file():
            raise ConfigError(f"profile {self.name}: no packaged scene {self.scene!r}")
        return path

    def scene_config(self):
        """The profile's merged scene (`write_configs`' scene.toml, validated)."""
        from celebi.sim.config import scene_from_dict

        return scene_from_dict(deep_merge(read_toml(self._base_scene(), "scene"), self.scene_overrides))

    def _base_skill(self, skill: str) -> Path:
        from celebi.skills.config import DEFAULTS_DIR

        return DEFAULTS_DIR / f"{skill}.toml"

    def fingerprint(self) -> str:
        h = hashlib.sha256(self.model_dump_json().encode())
        for path in (self._base_scene(), *(self._base_skill(s) for s in SKILLS)):
            h.update(path.read_bytes())
        update_with_physics_sources(h)
        return h.hexdigest()[:12]

    def task_dir(self) -> Path:
        if self.is_default:
            return DATA_DIR
        base = Path(os.environ.get("CELEBI_CACHE", Path.home() / ".cache" / "celebi"))
        return base / "tasks" / f"{self.name}-{self.fingerprint()}"

    def write_configs(self, out: Path) -> tuple[Path, dict[str, Path | None]]:
        """The merged scene and skill TOMLs of this profile, written into ``out``."""
        scene = out / "scene.toml"
        merged_scene = deep_merge(read_toml(self._base_scene(), "scene"), self.scene_overrides)
        scene.write_text(tomli_w.dumps(merged_scene))
        skills: dict[str, Path | None] = {}
        for skill in SKILLS:
            if skill not in self.skill_overrides:
                skills[skill] = None
                continue
            skills[skill] = out / f"{skill}_skill.toml"
            merged = deep_merge(read_toml(self._base_skill(skill), "skill"), self.skill_overrides[skill])
            skills[skill].write_text(tomli_w.dumps(merged))
        return scene, skills

    def ensure_tasks(self) -> Path:
        """The profile's task folder, generating the eight tasks there if they are missing.

        Generation re-initialises Taichi (one deterministic thread): call it before building a
        simulator in the same process.
        """
        from filelock import FileLock

        from celebi.tasks.generate import generate_tasks

        out = self.task_dir()
        if self.is_default:
            return out
        out.parent.mkdir(parents=True, exist_ok=True)
        # Processes sharing the cache (an experiment's workers, parallel test workers) generate once.
        with FileLock(out.with_name(out.name + ".lock")):
            if len(list_tasks(out)) < 8:
                out.mkdir(parents=True, exist_ok=True)
                scene, skills = self.write_configs(out)
                generate_tasks(out, scene=str(scene), excavate_config=skills["excavate"],
                               level_config=skills["level"])
        return out

    def task(self, name: str) -> Task:
        """A task of this profile by name (``excavate-1`` … ``level-4``)."""
        folder = self.ensure_tasks()
        path = folder / f"{name}.toml"
        if not path.is_file():
            known = ", ".join(list_tasks(folder))
            raise ConfigError(f"profile {self.name} has no task {name!r}; known: {known}")
        return Task.load(path)


def load_profile(name_or_path: str | Path) -> Profile:
    """A packaged profile by name (``default``, ``cpu``) or a profile TOML by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = PROFILES_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            known = ", ".join(sorted(p.stem for p in PROFILES_DIR.glob("*.toml")))
            raise ConfigError(f"unknown profile {str(name_or_path)!r}; known profiles: {known}")
    return validate_config(Profile, read_toml(path, "profile"), f"profile file {path}")
