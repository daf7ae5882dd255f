"""The Taichi runtime: one per process, chosen by architecture, precision and determinism.

Taichi's ``ti.init`` is process-global, so every simulator of a process shares one runtime.
`ensure_runtime` (re)initialises it only when the requested settings change; a change resets
Taichi and invalidates simulators built before it, which then refuse to run (see
`Runtime.generation`).

``arch="auto"`` means CUDA when a CUDA device is present, else the CPU (`resolve_arch`). The
probe (`cuda_available`) is Taichi's own driver check, made without initialising Taichi, never
``ti.gpu``, whose Vulkan/OpenGL probe crashes some machines without a GPU. Settings are compared
after resolution, so ``"auto"`` and ``"cpu"`` on a machine without CUDA are one runtime, not a
reset. On the CPU the runtime uses `cpu_threads` threads (one when deterministic); a scheduler
that reserves CPUs for a simulator asks for that many (`celebi.experiments.executors`).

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
LiveArch = Literal["cpu", "cuda"]
Precision = Literal["f32", "f64"]
ARCHS: tuple[str, ...] = ("auto", "cpu", "cuda")
#: Taichi's own setting of its CPU thread pool (``ti.init(cpu_max_num_threads=...)`` from the environment)
THREADS_VARIABLE = "TI_CPU_MAX_NUM_THREADS"


@dataclass(frozen=True)
class Runtime:
    """Settings of the live Taichi runtime; ``generation`` counts re-initialisations.

    ``cpu_threads``: the threads of Taichi's CPU pool (on CUDA, the host's, which kernels do not use).
    """

    arch: LiveArch
    precision: Precision
    deterministic: bool
    generation: int
    cpu_threads: int = 1

    @property
    def dtype(self):
        return ti.f64 if self.precision == "f64" else ti.f32


_current: Runtime | None = None
_requested: tuple | None = None
_cuda: bool | None = None


def check_arch(arch: str, field: str = "arch") -> Arch:
    """``arch`` if it is one of `ARCHS`, else a `ConfigError` naming ``field`` and the allowed values."""
    if arch not in ARCHS:
        raise ConfigError(f"{field} must be 'auto', 'cpu' or 'cuda', got {arch!r}")
    return arch  # type: ignore[return-value]


def resolve_arch(arch: str, cuda_present: bool, field: str = "arch") -> LiveArch:
    """The backend ``arch`` stands for: ``auto`` is CUDA when ``cuda_present``, else the CPU.

    ``cuda`` without a device is an error here, before Taichi is touched, rather than a silent CPU.
    """
    if check_arch(arch, field) == "cpu":
        return "cpu"
    if cuda_present:
        return "cuda"
    if arch == "cuda":
        raise ConfigError(
            f"{field}='cuda' was requested but no CUDA device is available; use 'auto' or 'cpu'"
        )
    return "cpu"


def cuda_available() -> bool:
    """Whether this process can run Taichi's CUDA backend (cached: the answer holds for the process).

    Taichi's own driver check, the one ``ti.init`` falls back by; it loads the CUDA driver library
    without a context and does not initialise Taichi, so it is safe on a machine without a GPU.
    """
    global _cuda
    if _cuda is None:
        from taichi.lang.misc import is_arch_supported

        ti._logging.set_logging_level(os.environ.get("TI_LOG_LEVEL", "error"))  # "libcuda.so not found"
        _cuda = bool(is_arch_supported(ti.cuda))
    return _cuda


def cpu_threads(deterministic: bool = False, environ: dict[str, str] | None = None,
                cpu_count: int | None = None) -> int:
    """The threads Taichi's CPU backend runs a simulator on: one when deterministic, else
    ``TI_CPU_MAX_NUM_THREADS`` when set, else Taichi's default, every logical CPU of the machine.

    ``environ`` and ``cpu_count`` default to this process's; a scheduler reserves this many CPUs.
    """
    if deterministic:
        return 1
    environ = os.environ if environ is None else environ
    text = environ.get(THREADS_VARIABLE, "").strip()
    if text:
        try:
            n = int(text)
        except ValueError:
            n = 0
        if n < 1:
            raise ConfigError(f"{THREADS_VARIABLE} must be a whole number >= 1, got {text!r}")
        return n
    return max(1, cpu_count if cpu_count is not None else (os.cpu_count() or 1))


def ensure_runtime(arch: Arch = "auto", precision: Precision = "f32", deterministic: bool = False) -> Runtime:
    """Return a runtime with these settings, initialising Taichi only if they differ from the live one.

    ``deterministic`` runs the CPU backend on one thread: atomic accumulation on the grid then
    happens in a fixed order and identical inputs give bit-identical results. With several
    threads (or on a GPU) results agree only to rounding.
    """
    global _current, _requested
    check_arch(arch)
    if precision not in ("f32", "f64"):
        raise ConfigError(f"precision must be 'f32' or 'f64', got {precision!r}")
    target = resolve_arch(arch, arch != "cpu" and cuda_available())
    key = (target, precision, bool(deterministic))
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
    ti.init(arch=ti.cuda if target == "cuda" else ti.cpu, **kwargs)
    cfg = ti.lang.impl.current_cfg()
    live = "cuda" if cfg.arch == ti.cuda else "cpu"
    if target == "cuda" and live != "cuda" and arch == "cuda":
        ti.reset()
        _current = _requested = None
        raise ConfigError(
            "arch='cuda' was requested but Taichi could not start CUDA; use arch='auto' or 'cpu'"
        )
    generation = 0 if _current is None else _current.generation + 1
    _current = Runtime(arch=live, precision=precision, deterministic=bool(deterministic),
                       generation=generation, cpu_threads=int(cfg.cpu_max_num_threads))
    _requested = key
    logger.info("Taichi runtime: %s", _current)
    return _current


def current_runtime() -> Runtime | None:
    """The live runtime, or None before the first `ensure_runtime`."""
    return _current
