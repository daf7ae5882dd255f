"""The library's named exceptions.

Every user-facing failure is one of these, with a message that names the offending field and
the allowed range, so a caller never has to read a traceback from deep inside Taichi or numpy.
"""


class CelebiError(Exception):
    """Base class of every error Celebi raises on purpose."""


class ConfigError(CelebiError, ValueError):
    """A configuration file or value is invalid (the message names the field and the rule)."""


class SimulationError(CelebiError, RuntimeError):
    """The simulation diverged or was used in a way its state does not allow."""
