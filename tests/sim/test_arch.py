"""`celebi.sim.runtime`'s choice of backend and threads: ``auto`` is CUDA only where there is one,
``cuda`` without a device is an error naming the field, and the CPU thread count is Taichi's."""

from __future__ import annotations

import pytest
import taichi as ti

from celebi.errors import ConfigError
from celebi.sim.runtime import check_arch, cpu_threads, cuda_available, ensure_runtime, resolve_arch


@pytest.mark.parametrize("arch, cuda_present, expected", [
    ("auto", True, "cuda"), ("auto", False, "cpu"),
    ("cpu", True, "cpu"), ("cpu", False, "cpu"),
    ("cuda", True, "cuda"),
])
def test_auto_is_cuda_only_where_there_is_one(arch, cuda_present, expected):
    assert resolve_arch(arch, cuda_present) == expected


def test_cuda_without_a_device_and_unknown_archs_are_errors_naming_the_field():
    with pytest.raises(ConfigError, match=r"--arch='cuda' was requested but no CUDA device"):
        resolve_arch("cuda", False, field="--arch")
    for bad in ("gpu", "vulkan", "CPU", ""):
        with pytest.raises(ConfigError, match=rf"model.arch must be 'auto', 'cpu' or 'cuda', got '{bad}'"):
            check_arch(bad, "model.arch")
        with pytest.raises(ConfigError, match="arch must be"):
            resolve_arch(bad, True)


def test_cpu_threads_are_taichis():
    """One thread when deterministic; else Taichi's own variable; else every logical CPU (Taichi's
    default), whatever the variable says for the deterministic case."""
    assert cpu_threads(deterministic=True, environ={"TI_CPU_MAX_NUM_THREADS": "8"}, cpu_count=16) == 1
    assert cpu_threads(environ={"TI_CPU_MAX_NUM_THREADS": " 3 "}, cpu_count=16) == 3
    assert cpu_threads(environ={}, cpu_count=16) == 16
    assert cpu_threads(environ={"TI_CPU_MAX_NUM_THREADS": ""}, cpu_count=4) == 4
    for bad in ("0", "-2", "two", "1.5"):
        with pytest.raises(ConfigError, match=f"NUM_THREADS must be a whole number >= 1, got '{bad}'"):
            cpu_threads(environ={"TI_CPU_MAX_NUM_THREADS": bad}, cpu_count=4)


@pytest.mark.skipif(cuda_available(), reason="checks the CPU fallback: this machine has CUDA")
def test_without_cuda_auto_is_the_cpu_runtime_and_not_a_reset(monkeypatch):
    """On a machine without CUDA ``auto`` and ``cpu`` are one runtime: asking for one after the other
    must not re-initialise Taichi (which would invalidate every simulator of the process), and
    ``cuda`` fails before Taichi is touched. The threads a scheduler reserves (`cpu_threads`) are the
    ones a fresh runtime really starts."""
    monkeypatch.delenv("TI_CPU_MAX_NUM_THREADS", raising=False)
    ensure_runtime("cpu", "f64")  # so that the next call initialises Taichi afresh
    cpu = ensure_runtime("cpu")
    auto = ensure_runtime("auto")
    assert auto is cpu and auto.arch == "cpu" and ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)
    assert auto.cpu_threads == ti.lang.impl.current_cfg().cpu_max_num_threads == cpu_threads()
    with pytest.raises(ConfigError, match="no CUDA device"):
        ensure_runtime("cuda")
    assert ensure_runtime("auto") is cpu
