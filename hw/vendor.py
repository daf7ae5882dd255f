"""Lazy imports of vendor SDKs, with a message that says how to install the missing one.

Drivers call :func:`import_vendor` in ``connect()``, so ``import hw`` (and every planning,
checking and simulated path) works without any vendor package installed.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from hw.errors import MissingDriverError


def import_vendor(module: str, *, driver: str, package: str, extra: str, note: str = "") -> ModuleType:
    """Import ``module`` or raise :class:`MissingDriverError` naming the PyPI package and extra."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        msg = (
            f"the {driver} driver needs the Python module {module!r} from the PyPI package {package!r}, "
            f"which is not installed: pip install 'celebi[{extra}]' (or pip install {package})"
        )
        raise MissingDriverError(msg + (f". {note}" if note else "")) from e
