"""Reading configuration files: one TOML reader and one way to report validation errors.

Every config loader of Celebi (scenes, skills, tasks, the hardware cell) goes through here, so a
missing file, broken TOML or a bad field reads the same everywhere: a `ConfigError` naming the
file, the field and the rule.
"""

from __future__ import annotations

import sys
from pathlib import Path

from pydantic import ValidationError

from celebi.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def read_toml(path: str | Path, what: str = "configuration") -> dict:
    """The parsed TOML file at ``path``; ``what`` names the kind of file in error messages."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{what} file not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{what} file {path} is not valid TOML: {e}") from None


def format_validation_error(err: ValidationError, what: str) -> str:
    """One line per invalid field: ``section.field: rule``."""
    lines = [f"{'.'.join(str(p) for p in item['loc']) or what}: {item['msg']}" for item in err.errors()]
    return f"invalid {what}: " + "; ".join(lines)
