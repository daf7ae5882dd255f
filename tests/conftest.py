"""Suite-wide set-up: a private cache per run for generated task folders, and Taichi compiling fast.

Taichi compiles every kernel of every distinct scene cold on a fresh clone, and its optimisation
passes are most of that time. The suite turns them off for float64 (``TI_ADVANCED_OPTIMIZATION=0``,
Taichi's own switch, inherited by the agents and CLIs the tests start; float32 keeps them, see
`celebi.sim.runtime`): the kernels are the same source and agree to rounding; they compile about
2.5× faster and run 5–15 % slower, the better trade on the tests' tiny scenes. Set the variable
to 1 to test the production build.
"""

from __future__ import annotations

import os
import tempfile


def pytest_configure(config) -> None:
    # A fresh cache per test run: profile tasks are generated once per run and never land in ~/.cache.
    os.environ.setdefault("CELEBI_CACHE", tempfile.mkdtemp(prefix="celebi-test-cache-"))
    os.environ.setdefault("TI_ADVANCED_OPTIMIZATION", "0")
