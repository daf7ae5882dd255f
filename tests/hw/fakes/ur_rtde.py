"""Fake ``rtde_control``, ``rtde_receive`` and ``dashboard_client`` (ur-rtde 1.6.5) around one
simulated UR controller."""

from __future__ import annotations

import datetime
import threading
import time
import types
from dataclasses import dataclass, field

ROBOT_MODE_RUNNING = 7
SAFETY_MODE_NORMAL, SAFETY_MODE_PROTECTIVE_STOP = 1, 3


@dataclass
class FakeURController:
    """The robot side: joint state, safety state and link, recorded commands, injected faults."""

    q: list[float] = field(default_factory=lambda: [0.0, -1.9, -1.7, -1.1, 1.5708, 0.0])
    qd: list[float] = field(default_factory=lambda: [0.0] * 6)  # rad/s: servo steps over their period
    reachable: bool = True
    link_up: bool = False
    program_running: bool = False
    protective_stop: bool = False
    emergency_stop: bool = False
    protective_stop_time: float | None = None
    calls: list[tuple[str, float]] = field(default_factory=list)  # (method, monotonic time)
    servo_q: list[list[float]] = field(default_factory=list)
    servo_args: list[tuple] = field(default_factory=list)
    servo_times: list[float] = field(default_factory=list)
    tcp: list[float] | None = None
    payload: tuple[float, list[float]] | None = None
    # Fault injection: after this many accepted servoJ calls.
    protective_stop_after_servo: int | None = None
    disconnect_after_servo: int | None = None
    move_path: list[list[float]] | None = None  # the running asynchronous moveJ path
    last_move_path: list[list[float]] | None = None
    move_started: float | None = None
    move_duration_s: float = 0.05
    # ur-rtde's watchdog, as its control script runs it: armed by setWatchdog(min_frequency), it stops
    # the script (and so the robot) once no kickWatchdog came for 1/min_frequency s
    watchdog_period_s: float | None = None
    last_kick: float = 0.0
    kicks: int = 0
    watchdog_tripped_at: float | None = None

    def record(self, name: str, at: float | None = None) -> None:
        self.calls.append((name, time.monotonic() if at is None else at))

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]

    def arm_watchdog(self, min_frequency: float) -> None:
        self.watchdog_period_s, self.last_kick = 1.0 / min_frequency, time.monotonic()
        threading.Thread(target=self._watch, daemon=True).start()

    def _watch(self) -> None:
        """The controller's side: checks every millisecond, like the script's own loop."""
        while self.watchdog_tripped_at is None and self.link_up:
            if self.program_running and time.monotonic() - self.last_kick > self.watchdog_period_s:
                self.program_running, self.qd = False, [0.0] * 6
                self.watchdog_tripped_at = time.monotonic()
                self.record("watchdog stopped the control script")
                return
            time.sleep(0.001)

    def trigger_protective_stop(self) -> None:
        self.protective_stop, self.program_running = True, False
        self.protective_stop_time = time.monotonic()
        self.move_path = None


class AsyncOperationStatus:
    def __init__(self, running: bool, progress: int):
        self._running, self._progress = running, progress

    def isAsyncOperationRunning(self) -> bool:  # noqa: N802 (vendor API)
        return self._running

    def progress(self) -> int:
        return self._progress


def make_modules(ctrl: FakeURController) -> dict[str, types.ModuleType]:
    """The three ur-rtde modules, bound to ``ctrl``."""

    class RTDEControlInterface:
        def __init__(
            self,
            hostname: str,
            frequency: float = -1.0,
            flags: int = 1,
            ur_cap_port: int = 50002,
            rt_priority: int = 0,
        ):
            ctrl.record("control.__init__")
            if not ctrl.reachable:
                raise RuntimeError(f"Failed to connect to RTDE server {hostname}:30004: Connection timed out")
            self.period = 1.0 / frequency if frequency > 0 else 0.002
            ctrl.link_up = True
            ctrl.program_running = not ctrl.protective_stop
            self._connected = True

        def isConnected(self) -> bool:  # noqa: N802
            return self._connected and ctrl.link_up

        def isProgramRunning(self) -> bool:  # noqa: N802
            return ctrl.program_running

        def initPeriod(self) -> datetime.timedelta:  # noqa: N802
            # the cycle starts at the instant returned (a timedelta rounds it to the microsecond,
            # so recording an earlier, unrounded reading could put it up to 0.5 µs off)
            start = datetime.timedelta(seconds=time.monotonic())
            ctrl.record("initPeriod", start.total_seconds())
            return start

        def waitPeriod(self, t_cycle_start: datetime.timedelta) -> None:  # noqa: N802
            ctrl.record("waitPeriod")
            deadline = t_cycle_start.total_seconds() + self.period
            remaining = deadline - time.monotonic()
            if remaining > 0.0005:
                time.sleep(remaining - 0.0005)
            while time.monotonic() < deadline:  # ur-rtde spins the last part for accuracy
                pass

        def servoJ(self, q, speed, acceleration, time_, lookahead_time, gain) -> bool:  # noqa: N802
            ctrl.record("servoJ")
            if len(q) != 6:
                raise ValueError(f"servoJ: q must have 6 elements, got {len(q)}")
            if not 0.03 <= lookahead_time <= 0.2:
                raise ValueError("lookahead_time is not within range [0.03, 0.2]")
            if not 100 <= gain <= 2000:
                raise ValueError("gain is not within range [100, 2000]")
            if not (self.isConnected() and ctrl.program_running):
                return False
            ctrl.servo_q.append(list(q))
            ctrl.servo_args.append((speed, acceleration, time_, lookahead_time, gain))
            ctrl.servo_times.append(time.monotonic())
            ctrl.qd = [(b - a) / time_ for a, b in zip(ctrl.q, q, strict=True)]
            ctrl.q = list(q)
            n = len(ctrl.servo_q)
            if ctrl.protective_stop_after_servo is not None and n >= ctrl.protective_stop_after_servo:
                ctrl.trigger_protective_stop()
            if ctrl.disconnect_after_servo is not None and n >= ctrl.disconnect_after_servo:
                ctrl.link_up = False
            return True

        def servoStop(self, a: float = 10.0) -> bool:  # noqa: N802
            ctrl.record("servoStop")
            ctrl.qd = [0.0] * 6
            return self.isConnected() and ctrl.program_running

        def stopJ(self, a: float = 2.0, asynchronous: bool = False) -> None:  # noqa: N802
            ctrl.record("stopJ")
            ctrl.move_path, ctrl.qd = None, [0.0] * 6

        def moveJ(self, *args, **kwargs) -> bool:  # noqa: N802
            ctrl.record("moveJ")
            path = args[0]
            if not (isinstance(path, list) and path and isinstance(path[0], list)):
                raise TypeError("this fake implements only the path overload moveJ(path, asynchronous)")
            if any(len(p) != 9 for p in path):
                raise ValueError("each moveJ path entry must be [q1..q6, speed, acceleration, blend]")
            asynchronous = kwargs.get("asynchronous", args[1] if len(args) > 1 else False)
            if not (self.isConnected() and ctrl.program_running):
                return False
            ctrl.move_path, ctrl.last_move_path, ctrl.move_started = path, path, time.monotonic()
            if not asynchronous:
                ctrl.q, ctrl.move_path = list(path[-1][:6]), None
            return True

        def getAsyncOperationProgressEx(self) -> AsyncOperationStatus:  # noqa: N802
            if ctrl.move_path is None:
                return AsyncOperationStatus(False, -1)
            frac = (time.monotonic() - ctrl.move_started) / ctrl.move_duration_s
            if frac >= 1.0:
                ctrl.q, ctrl.move_path = list(ctrl.move_path[-1][:6]), None
                return AsyncOperationStatus(False, -1)
            return AsyncOperationStatus(True, int(frac * len(ctrl.move_path)))

        def setTcp(self, tcp_offset) -> bool:  # noqa: N802
            ctrl.record("setTcp")
            ctrl.tcp = list(tcp_offset)
            return True

        def setPayload(self, mass: float, cog=()) -> bool:  # noqa: N802
            ctrl.record("setPayload")
            ctrl.payload = (float(mass), list(cog))
            return True

        def reuploadScript(self) -> bool:  # noqa: N802
            ctrl.record("reuploadScript")
            if ctrl.protective_stop or ctrl.program_running:
                return False
            ctrl.program_running = True
            return True

        def setWatchdog(self, min_frequency: float = 10.0) -> bool:  # noqa: N802
            ctrl.record("setWatchdog")
            if not min_frequency > 0:
                raise ValueError("min_frequency must be > 0")
            ctrl.arm_watchdog(min_frequency)
            return True

        def kickWatchdog(self) -> bool:  # noqa: N802
            if not self.isConnected():
                return False
            ctrl.last_kick, ctrl.kicks = time.monotonic(), ctrl.kicks + 1
            return True

        def stopScript(self) -> None:  # noqa: N802
            ctrl.record("stopScript")
            ctrl.program_running = False

        def triggerProtectiveStop(self) -> bool:  # noqa: N802
            ctrl.trigger_protective_stop()
            return True

        def disconnect(self) -> None:
            ctrl.record("control.disconnect")
            self._connected = False

    class RTDEReceiveInterface:
        def __init__(
            self,
            hostname: str,
            frequency: float = -1.0,
            variables: list | None = None,
            verbose: bool = False,
            use_upper_range_registers: bool = False,
            rt_priority: int = 0,
        ):
            ctrl.record("receive.__init__")
            if not ctrl.reachable:
                raise RuntimeError(f"Failed to connect to RTDE server {hostname}:30004: Connection timed out")
            self._connected = True
            self._t0 = time.monotonic()

        def isConnected(self) -> bool:  # noqa: N802
            return self._connected and ctrl.link_up

        def getActualQ(self) -> list[float]:  # noqa: N802
            return list(ctrl.q)

        def getActualQd(self) -> list[float]:  # noqa: N802
            return list(ctrl.qd)

        def isProtectiveStopped(self) -> bool:  # noqa: N802
            return ctrl.protective_stop

        def isEmergencyStopped(self) -> bool:  # noqa: N802
            return ctrl.emergency_stop

        def getRobotMode(self) -> int:  # noqa: N802
            return ROBOT_MODE_RUNNING

        def getSafetyMode(self) -> int:  # noqa: N802
            return SAFETY_MODE_PROTECTIVE_STOP if ctrl.protective_stop else SAFETY_MODE_NORMAL

        def getTimestamp(self) -> float:  # noqa: N802
            return time.monotonic() - self._t0

        def disconnect(self) -> None:
            ctrl.record("receive.disconnect")
            self._connected = False

    class DashboardClient:
        def __init__(self, hostname: str, port: int = 29999, verbose: bool = False):
            self._connected = False

        def connect(self, timeout_ms: int = 2000) -> None:
            ctrl.record("dashboard.connect")
            if not ctrl.reachable:
                raise RuntimeError("Dashboard: connection timed out")
            self._connected = True

        def isConnected(self) -> bool:  # noqa: N802
            return self._connected

        def closeSafetyPopup(self) -> None:  # noqa: N802
            ctrl.record("closeSafetyPopup")

        def unlockProtectiveStop(self) -> None:  # noqa: N802
            ctrl.record("unlockProtectiveStop")
            if ctrl.protective_stop_time is not None and time.monotonic() - ctrl.protective_stop_time < 5.0:
                raise RuntimeError(
                    "Cannot unlock protective stop until 5s after occurrence. Always inspect "
                    "cause of protective stop before unlocking"
                )
            ctrl.protective_stop = False

        def disconnect(self) -> None:
            ctrl.record("dashboard.disconnect")
            self._connected = False

    control = types.ModuleType("rtde_control")
    control.RTDEControlInterface = RTDEControlInterface
    control.AsyncOperationStatus = AsyncOperationStatus
    receive = types.ModuleType("rtde_receive")
    receive.RTDEReceiveInterface = RTDEReceiveInterface
    dashboard = types.ModuleType("dashboard_client")
    dashboard.DashboardClient = DashboardClient
    return {"rtde_control": control, "rtde_receive": receive, "dashboard_client": dashboard}
