"""The library's named exceptions, and the one way a command line reports them.

Every user-facing failure is one of these, with a message that names the offending field and
the allowed range, so a caller never has to read a traceback from deep inside Taichi or numpy.
Every command of both command trees (``celebi``, ``celebi-agent``) runs under `exit_codes`: an
error is one line ``error: <message>`` on stderr and the error's ``exit_code`` (2, bad input,
unless the error says otherwise: ``celebi-agent``'s errors carry 1 and 3–7).
"""

from __future__ import annotations

import contextlib
import sys


class CelebiError(Exception):
    """Base class of every error Celebi raises on purpose."""

    #: the exit status of a command that stops on this error (2: bad input)
    exit_code: int = 2


class ConfigError(CelebiError, ValueError):
    """A configuration file or value is invalid (the message names the field and the rule)."""


class SimulationError(CelebiError, RuntimeError):
    """The simulation diverged or was used in a way its state does not allow."""


def exit_code_of(error: BaseException) -> int | None:
    """The exit status a command line gives ``error``: a `CelebiError`'s ``exit_code``, or the integer
    ``exit_code`` another exception carries; None for anything else (a bug, whose traceback shows)
    and for typer's (click's) own exits and usage errors, which it reports itself."""
    if isinstance(error, CelebiError):
        return int(error.exit_code)
    code = getattr(error, "exit_code", None)
    if not isinstance(error, Exception) or not isinstance(code, int) or isinstance(code, bool):
        return None
    own = any(cls.__module__.partition(".")[0] in ("typer", "click") for cls in type(error).__mro__)
    return None if own else code


class exit_codes(contextlib.ContextDecorator):  # lower case: used like a function, @exit_codes()
    """The one mapping of errors to exit codes, as a decorator of a command (``@exit_codes()``) or a
    ``with`` block: an error `exit_code_of` knows becomes ``error: <message>`` on stderr and exits
    with its code; any other exception passes unchanged."""

    def __enter__(self) -> exit_codes:
        return self

    def __exit__(self, kind, error, traceback) -> bool:
        code = None if error is None else exit_code_of(error)
        if code is None:
            return False
        sys.stdout.flush()
        print(f"error: {error}", file=sys.stderr, flush=True)
        raise SystemExit(code) from error

    def __call__(self, fn):
        command = super().__call__(fn)
        command.maps_errors = True  # kept by functools.wraps: `tests/core/test_command_lines.py` reads it
        return command
