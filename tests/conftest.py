"""Suite-wide set-up: generated task folders (experiment profiles) go to one private cache per run."""

from __future__ import annotations

import os
import tempfile


def pytest_configure(config) -> None:
    # A fresh cache per test run: profile tasks are generated once per run and never land in ~/.cache.
    os.environ.setdefault("CELEBI_CACHE", tempfile.mkdtemp(prefix="celebi-test-cache-"))
