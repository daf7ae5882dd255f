"""The host a bit-for-bit record was made on: float64 results agree bit for bit on one kind of CPU
only (Taichi's LLVM compiles for the host), so such records keep one variant per kind of CPU."""

from __future__ import annotations

import platform
from pathlib import Path


def cpu_name() -> str:
    """The host CPU's model name (what a variant was recorded on)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
