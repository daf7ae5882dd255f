"""Suite-wide set-up: generated task folders (experiment profiles) go to one private cache per run."""

from __future__ import annotations

import os
import tempfile


def pytest_configure(config) -> None:
    # A fresh cache per test run: profile tasks are generated once per run and never land in ~/.cache.
    os.environ.setdefault("CELEBI_CACHE", tempfile.mkdtemp(prefix="celebi-test-cache-"))


# Test files that compile many simulator layouts or run agents, heaviest first (cold-cache seconds
# measured on the 2-core CI-like VM). `make test` deals whole files to its workers in collection
# order (`--dist loadfile`); dealing these first keeps one of them from running alone at the end.
HEAVY_FIRST = (
    "tests/agents/test_agents.py",  # ~300 s: agent processes with their world simulation, the loop
    "tests/sim/test_gradients.py",  # ~300 s
    "tests/sim/test_gradients_f32.py",  # ~250 s: both precisions (Taichi re-initialised)
    "tests/experiments/test_experiment.py",  # ~250 s
    "tests/sim/test_sleep.py",  # ~200 s
    "tests/tasks/test_whole_skill_gradient.py",  # ~200 s
    "tests/sim/test_container.py",
    "tests/sim/test_tool.py",
    "tests/sim/test_validation.py",
    "tests/sim/test_physics.py",
    "tests/sim_mocks/test_sim_mocks.py",
)


def pytest_collection_modifyitems(session, config, items) -> None:
    rank = {path: i for i, path in enumerate(HEAVY_FIRST)}
    root = config.rootpath
    items.sort(key=lambda item: rank.get(item.path.relative_to(root).as_posix(), len(rank)))
