"""Configuration of the UR5e driver (ur-rtde)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from celebi.errors import ConfigError
from hw.config import Transform


@dataclass(frozen=True, kw_only=True)
class UR5eConfig:
    """How to reach and drive a UR5e over RTDE.

    Examples:
        UR5eConfig(host="192.168.56.101")                  # URSim or a real arm, servoJ at 500 Hz
        UR5eConfig(host="10.0.0.2", motion="movej")        # controller-timed moveJ path instead
    """

    host: str
    name: str = "ur5e"
    frequency_hz: float = 500.0  # RTDE and servo rate; e-Series: 500 Hz, trajectories use dt = 1/this
    # "servoj" streams every sample (the plan's timing is the robot's timing);
    # "movej" sends a subsampled moveJ path the controller times itself (coarse moves only).
    motion: Literal["servoj", "movej"] = "servoj"
    servo_lookahead_time_s: float = 0.1  # ur-rtde allows [0.03, 0.2]; larger is smoother and lags more
    servo_gain: float = 300.0  # ur-rtde allows [100, 2000]
    stop_deceleration_radps2: float = 2.0  # used by stop(), abort and servoStop
    start_tolerance_rad: float = 0.01  # the robot must be this close to the trajectory's first sample
    status_check_every: int = 1  # samples between protective-stop / link checks while streaming
    movej_waypoint_spacing_s: float = 0.1
    movej_blend_m: float = 0.0  # moveJ blend radius (UR: metres of tool motion); 0 stops at each
    # Sets the controller's TCP on connect, so its own safety limits (TCP speed, planes) apply to
    # the shovel tip; None leaves the controller's TCP as configured on the pendant.
    tcp: Transform | None = None
    # Safety: never unlock a protective stop automatically; unlock_protective_stop() is explicit.
    protective_stop_unlock_wait_s: float = 5.0  # UR refuses an unlock earlier than 5 s after the stop

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host:
            raise ConfigError(f"UR5eConfig.host must be a non-empty host name or IP, got {self.host!r}")
        if self.motion not in ("servoj", "movej"):
            raise ConfigError(f"UR5eConfig.motion must be 'servoj' or 'movej', got {self.motion!r}")
        ranges = {
            "frequency_hz": (1.0, 500.0),
            "servo_lookahead_time_s": (0.03, 0.2),
            "servo_gain": (100.0, 2000.0),
            "stop_deceleration_radps2": (0.1, 40.0),
            "start_tolerance_rad": (1e-6, 0.5),
            "movej_waypoint_spacing_s": (0.002, 10.0),
            "movej_blend_m": (0.0, 0.5),
            "protective_stop_unlock_wait_s": (5.0, 600.0),
        }
        for name, (lo, hi) in ranges.items():
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ConfigError(f"UR5eConfig.{name} must be in [{lo}, {hi}], got {v!r}")
        if not (isinstance(self.status_check_every, int) and self.status_check_every >= 1):
            raise ConfigError(
                f"UR5eConfig.status_check_every must be an integer >= 1, got {self.status_check_every!r}"
            )

    @property
    def dt_s(self) -> float:
        return 1.0 / self.frequency_hz
