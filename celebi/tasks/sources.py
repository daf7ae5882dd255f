"""The source files whose change can change a simulated result: part of every result cache's key.

A task folder generated for a profile, a finished experiment run and a cached causal map are all
reused while these files are unchanged. Command lines, benchmarks and the validation study are left
out: editing them changes no rollout.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

CELEBI = Path(__file__).parents[1]
_PACKAGES = ("sim", "skills", "features", "perception")
_TASK_MODULES = ("environment.py", "generate.py", "rollout.py", "task.py")
_NOT_PHYSICS_FILES = {"cli.py"}
_NOT_PHYSICS_DIRS = (CELEBI / "sim" / "validation",)


def physics_sources() -> list[Path]:
    """The source files a task's generation and a rollout execute, in a fixed order."""
    files = [
        f
        for package in _PACKAGES
        for f in sorted((CELEBI / package).rglob("*.py"))
        if f.name not in _NOT_PHYSICS_FILES and not any(d in f.parents for d in _NOT_PHYSICS_DIRS)
    ]
    return files + [CELEBI / "tasks" / name for name in _TASK_MODULES]


def update_with_files(h: hashlib._Hash, files: list[Path]) -> None:
    """Feed the content of ``files``, in order, into the hash ``h``."""
    for f in files:
        h.update(f.read_bytes())


def update_with_physics_sources(h: hashlib._Hash) -> None:
    """Feed the content of every physics source file into the hash ``h``."""
    update_with_files(h, physics_sources())
