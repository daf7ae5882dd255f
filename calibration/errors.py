"""Why a calibration is not written: a named check that failed, with its value and its limit."""

from __future__ import annotations

from celebi.errors import CelebiError


class CalibrationError(CelebiError, RuntimeError):
    """A calibration's result failed a check (the message names it); nothing was written.

    Exit status 1 (a failed run): the input was readable, the measurement was not good enough.
    """

    exit_code = 1

    def __init__(self, check: str, message: str):
        super().__init__(f"check {check!r} failed: {message}")
        self.check = check
