"""Configuration files: one TOML reader, one strict model base, one way to report errors.

Every config of Celebi (cells, scenes, skills, tasks, the hardware settings, device configs) is a
`ConfigModel`: strict types (a string is never read as a number), frozen, and unknown keys refused
with the list of the allowed ones, so a typo cannot fall back to a default unnoticed. Loading goes
through `validate_config` / `load_config`, so a missing file, broken TOML or a bad field reads the
same everywhere: a `ConfigError` naming the file, the field and the rule.
"""

from __future__ import annotations

import contextvars
import sys
import types
from pathlib import Path
from typing import Annotated, Any, TypeVar, Union, get_args, get_origin

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from celebi.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

M = TypeVar("M", bound="ConfigModel")

# How many validations are running: pydantic calls a model's own __init__ for nested models too,
# and only the outermost one turns pydantic's error into a ConfigError (so its fields keep their paths).
_DEPTH = contextvars.ContextVar("celebi_config_depth", default=0)


def _tuple(value: Any) -> Any:
    """TOML and JSON give lists; fixed-length vectors are tuples."""
    return tuple(value) if isinstance(value, list) else value


FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Vec3 = Annotated[tuple[FiniteFloat, FiniteFloat, FiniteFloat], BeforeValidator(_tuple)]
PositiveVec3 = Annotated[tuple[PositiveFloat, PositiveFloat, PositiveFloat], BeforeValidator(_tuple)]


class ConfigModel(BaseModel):
    """Base of every configuration: strict, frozen, and unknown keys refused by name.

    Built in Python (``Model(field=...)``) or from a file (`validate_config`, `load_config`),
    a bad value raises `ConfigError` through the one formatter below.
    """

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True, validate_default=True)

    def __init__(self, **data: Any) -> None:
        token = _DEPTH.set(_DEPTH.get() + 1)
        try:
            super().__init__(**data)
        except ValidationError as e:
            if _DEPTH.get() > 1:
                raise
            raise ConfigError(format_validation_error(e, type(self).__name__, type(self))) from None
        finally:
            _DEPTH.reset(token)

    def replace(self: M, **changes: Any) -> M:
        """A copy with some fields replaced, validated like a fresh config."""
        return validate_config(type(self), {**dict(self), **changes}, type(self).__name__)


def read_toml(path: str | Path, what: str = "configuration") -> dict:
    """The parsed TOML file at ``path``; ``what`` names the kind of file in error messages."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{what} file not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{what} file {path} is not valid TOML: {e}") from None


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    """The pydantic models an annotation can hold (through Annotated, unions, lists, dicts)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    if get_origin(annotation) in (Annotated, Union, types.UnionType, list, tuple, dict):
        return [m for arg in get_args(annotation) for m in _models_in(arg)]
    return []


def _allowed_keys(model: type[BaseModel] | None, loc: tuple) -> list[str] | None:
    """The field names of the model found at ``loc`` inside ``model`` (None if it cannot be told)."""
    current = [model] if model is not None else []
    for part in loc:
        if isinstance(part, int):
            continue  # an index into a list of models
        nxt = [m for c in current if part in c.model_fields
               for m in _models_in(c.model_fields[part].annotation)]
        current = nxt or [c for c in current if part not in c.model_fields]  # union member tags
    return sorted(current[0].model_fields) if len(current) == 1 else None


def format_validation_error(err: ValidationError, what: str, model: type[BaseModel] | None = None) -> str:
    """One line per invalid field: ``section.field: rule``; an unknown key lists the allowed ones."""
    lines = []
    for item in err.errors():
        loc = tuple(item["loc"])
        msg = item["msg"].removeprefix("Value error, ")
        if item["type"] == "extra_forbidden":
            allowed = _allowed_keys(model, loc[:-1])
            msg = "unknown key" + (f"; allowed: {', '.join(allowed)}" if allowed else "")
        lines.append(f"{'.'.join(str(p) for p in loc) or what}: {msg}")
    return f"invalid {what}: " + "; ".join(lines)


def validate_config(model: type[M], data: Any, what: str) -> M:
    """``data`` validated as ``model``; a `ConfigError` naming every bad field otherwise."""
    token = _DEPTH.set(_DEPTH.get() + 1)
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, what, model)) from None
    finally:
        _DEPTH.reset(token)


def load_config(model: type[M], path: str | Path, what: str) -> M:
    """The TOML file at ``path`` validated as ``model`` (errors name the file)."""
    return validate_config(model, read_toml(path, what), f"{what} ({path})")


def load_config_over_defaults(model: type[M], defaults: str | Path, path: str | Path | None, what: str) -> M:
    """The packaged TOML ``defaults`` with the file at ``path`` (if any) laid over it, table by table
    (`deep_merge`: a file lists only what differs from the defaults), validated as ``model``."""
    data = read_toml(defaults, what)
    if path is not None:
        data = deep_merge(data, read_toml(path, what))
    return validate_config(model, data, f"{what} ({path or defaults})")


def deep_merge(base: dict, override: dict) -> dict:
    """``base`` with ``override`` laid over it, table by table (override wins)."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_list(text: str) -> list[str]:
    """A command-line list, the one syntax of every list flag: comma-separated values, ``--flag=a,b,c``
    (blank entries are skipped)."""
    return [part.strip() for part in str(text).split(",") if part.strip()]


def parse_floats(text: str, flag: str, count: int | None = None, example: str = "") -> tuple[float, ...]:
    """The numbers of a list flag (``--theta=0.1,-0.3,0``); a non-number is an error naming its
    position, and with ``count`` another number of values is an error naming the count wanted
    (``example``: the values' names, shown as ``flag=example``)."""
    values = []
    for i, part in enumerate(parse_list(text)):
        try:
            values.append(float(part))
        except ValueError:
            raise ConfigError(f"{flag} entry {i} is not a number: {part!r}") from None
    if count is not None and len(values) != count:
        shape = f" ({flag}={example})" if example else ""
        raise ConfigError(f"{flag} takes {count} comma-separated numbers{shape}, got {len(values)}: {text!r}")
    return tuple(values)
