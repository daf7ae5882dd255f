"""Named exceptions of the hardware layer.

Each subclasses both :class:`celebi.errors.CelebiError` and the matching built-in, so callers can
catch "anything Celebi raised on purpose" or the usual ``ValueError`` / ``ConnectionError``.
Messages name the offending quantity, its value and the allowed range.
"""

from __future__ import annotations

from celebi.errors import CelebiError, ConfigError

__all__ = [
    "BranchFlipError",
    "ConfigError",
    "ConnectionLostError",
    "DeviceAlreadyConnectedError",
    "DeviceNotConnectedError",
    "HardwareError",
    "IKError",
    "MissingDriverError",
    "ProtectiveStopError",
    "SafetyViolation",
    "SingularityError",
    "TrajectoryLimitError",
    "UnreachableError",
]


class HardwareError(CelebiError, RuntimeError):
    """A device reported a fault or was used in a way its state does not allow."""


class IKError(CelebiError, ValueError):
    """Inverse kinematics found no acceptable configuration for a target pose."""


class UnreachableError(IKError):
    """The target pose lies outside the arm's reach or its joint limits."""


class SingularityError(IKError):
    """The target pose is at (or too close to) a kinematic singularity."""


class BranchFlipError(IKError):
    """Consecutive path samples were solved on different IK branches (an elbow or wrist flip)."""


class TrajectoryLimitError(CelebiError, ValueError):
    """A joint trajectory exceeds a joint position, speed or acceleration limit."""


class SafetyViolation(CelebiError, ValueError):
    """A motion request failed one or more safety checks; ``violations`` lists every reason."""

    def __init__(self, violations: list[str]):
        self.violations = list(violations)
        super().__init__("motion request rejected: " + "; ".join(self.violations))


class DeviceNotConnectedError(CelebiError, ConnectionError):
    """The device must be connected first."""


class DeviceAlreadyConnectedError(CelebiError, ConnectionError):
    """``connect()`` was called on a device that is already connected."""


class ConnectionLostError(CelebiError, ConnectionError):
    """The link to the device dropped while it was in use."""


class ProtectiveStopError(HardwareError):
    """The robot is in a protective (or emergency) stop; motion needs an operator to clear it."""


class MissingDriverError(CelebiError, ImportError):
    """A real driver's vendor package is not installed; the message says how to install it."""
