"""Configuration of the UR5e driver (ur-rtde)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from celebi.config_io import ConfigModel, FiniteFloat
from celebi.geometry import Pose


class UR5eConfig(ConfigModel):
    """How to reach and drive a UR5e over RTDE; ur-rtde's own ranges are the fields' bounds.

    Examples:
        UR5eConfig(host="192.168.56.101")                  # URSim or a real arm, servoJ at 500 Hz
        UR5eConfig(host="10.0.0.2", motion="movej")        # controller-timed moveJ path instead
    """

    host: Annotated[str, Field(min_length=1)]  # host name or IP of the controller
    name: str = "ur5e"
    # RTDE and servo rate; e-Series: 500 Hz, trajectories use dt = 1/this
    frequency_hz: Annotated[FiniteFloat, Field(ge=1.0, le=500.0)] = 500.0
    # "servoj" streams every sample (the plan's timing is the robot's timing);
    # "movej" sends a subsampled moveJ path the controller times itself (coarse moves only).
    motion: Literal["servoj", "movej"] = "servoj"
    # larger is smoother and lags more
    servo_lookahead_time_s: Annotated[FiniteFloat, Field(ge=0.03, le=0.2)] = 0.1
    servo_gain: Annotated[FiniteFloat, Field(ge=100.0, le=2000.0)] = 300.0
    # used by stop(), an abort and servoStop
    stop_deceleration_radps2: Annotated[FiniteFloat, Field(ge=0.1, le=40.0)] = 2.0
    # the robot must be this close to the trajectory's first sample
    start_tolerance_rad: Annotated[FiniteFloat, Field(ge=1e-6, le=0.5)] = 0.01
    status_check_every: Annotated[int, Field(ge=1)] = 1  # samples between protective-stop / link checks
    movej_waypoint_spacing_s: Annotated[FiniteFloat, Field(ge=0.002, le=10.0)] = 0.1
    movej_blend_m: Annotated[FiniteFloat, Field(ge=0.0, le=0.5)] = 0.0  # moveJ blend radius; 0 stops at each
    # Sets the controller's TCP on connect, so its own safety limits (TCP speed, planes) apply to
    # the shovel tip (e.g. the cell's `shovel.flange_T_tool`); None leaves the pendant's TCP.
    tcp: Pose | None = None
    # Sets the controller's payload on connect (mass kg, centre of mass in the flange frame m; e.g. the
    # cell's `shovel.payload()`): its collision detection and dynamics depend on it. None: the pendant's.
    payload: tuple[Annotated[FiniteFloat, Field(ge=0.0, le=5.0)],
                   tuple[FiniteFloat, FiniteFloat, FiniteFloat]] | None = None
    # ur-rtde's watchdog (setWatchdog on connect): the controller stops the control script — and so
    # the robot — when the driver has not kicked it for 1/this s: while a motion streams the servo loop
    # kicks every cycle, otherwise a thread does; a hung agent therefore stops the robot.
    watchdog_min_frequency_hz: Annotated[FiniteFloat, Field(ge=1.0, le=500.0)] = 10.0
    # Safety: never unlock a protective stop automatically; unlock_protective_stop() is explicit.
    # UR refuses an unlock earlier than 5 s after the stop.
    protective_stop_unlock_wait_s: Annotated[FiniteFloat, Field(ge=5.0, le=600.0)] = 5.0

    @property
    def dt_s(self) -> float:
        return 1.0 / self.frequency_hz
