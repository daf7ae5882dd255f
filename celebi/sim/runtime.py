"""The Taichi runtime: one per process, chosen by architecture, precision and determinism.

Taichi's ``ti.init`` is process-global, so every simulator of a process shares one runtime.
`ensure_runtime` (re)initialises it only when the requested settings change; a change resets
Taichi and invalidates simulators built before it, which then refuse to run (see
`Runtime.generation`). ``arch="auto"`` asks for CUDA and falls back to the CPU cleanly — unlike
``ti.gpu``, whose Vulkan/OpenGL probe can crash machines without a GPU.

Taichi's own ``TI_*`` environment variables apply, with one exception: a float32 runtime keeps
Taichi's advanced optimisations on whatever ``TI_ADVANCED_OPTIMIZATION`` says, because Taichi 1.7
derives wrong float32 reverse-mode kernels without them (the gradient of v·v comes out zero;
`tests/sim/test_runtime.py`). Float64 honours it: ``TI_ADVANCED_OPTIMIZATION=0`` compiles about
2.5× faster and runs 5–15 % slower, which the test suite uses.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import Literal

import taichi as ti

from celebi.errors import ConfigError

logger = logging.getLogger(__name__)

Arch = Literal["auto", "cpu", "cuda"]
Precision = Literal["f32", "f64"]


@dataclass(frozen=True)
class Runtime:
    """Settings of the live Taichi runtime; ``generation`` counts re-initialisations."""

    arch: Literal["cpu", "cuda"]
    precision: Precision
    deterministic: bool
    generation: int

    @property
    def dtype(self):
        return ti.f64 if self.precision == "f64" else ti.f32


_current: Runtime | None = None
_requested: tuple | None = None


def ensure_runtime(arch: Arch = "auto", precision: Precision = "f32", deterministic: bool = False) -> Runtime:
    """Return a runtime with these settings, initialising Taichi only if they differ from the live one.

    ``deterministic`` runs the CPU backend on one thread: atomic accumulation on the grid then
    happens in a fixed order and identical inputs give bit-identical results. With several
    threads (or on a GPU) results agree only to rounding.
    """
    global _current, _requested
    if arch not in ("auto", "cpu", "cuda"):
        raise ConfigError(f"arch must be 'auto', 'cpu' or 'cuda', got {arch!r}")
    if precision not in ("f32", "f64"):
        raise ConfigError(f"precision must be 'f32' or 'f64', got {precision!r}")
    key = (arch, precision, bool(deterministic))
    if _current is not None and _requested == key:
        return _current
    if _current is not None:
        ti.reset()
    kwargs = dict(
        default_fp=ti.f64 if precision == "f64" else ti.f32,
        random_seed=0,
        log_level=os.environ.get("TI_LOG_LEVEL", "error"),  # Taichi's AD compiler warns loudly and harmlessly
    )
    if deterministic:
        kwargs["cpu_max_num_threads"] = 1
    if precision == "f32":
        kwargs["advanced_optimization"] = True  # see the module's docstring
        if os.environ.get("TI_ADVANCED_OPTIMIZATION", "").strip() == "0":
            logger.warning(
                "TI_ADVANCED_OPTIMIZATION=0 is ignored for float32: Taichi 1.7 derives wrong float32 "
                "gradients without its advanced optimisations"
            )
    ti.init(arch=ti.cpu if arch == "cpu" else ti.cuda, **kwargs)
    live = "cuda" if ti.lang.impl.current_cfg().arch == ti.cuda else "cpu"
    if arch == "cuda" and live != "cuda":
        ti.reset()
        _current = _requested = None
        raise ConfigError(
            "arch='cuda' was requested but no CUDA device is available; use arch='auto' or 'cpu'"
        )
    generation = 0 if _current is None else _current.generation + 1
    _current = Runtime(
        arch=live, precision=precision, deterministic=bool(deterministic), generation=generation
    )
    _requested = key
    logger.info("Taichi runtime: %s", _current)
    return _current


def current_runtime() -> Runtime | None:
    """The live runtime, or None before the first `ensure_runtime`."""
    return _current
