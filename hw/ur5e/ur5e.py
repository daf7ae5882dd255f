"""UR5e driver over ur-rtde: streamed servoJ (or a moveJ path), protective stop and link handling.

ur-rtde's three interfaces are used as Universal Robots intends: ``RTDEReceiveInterface`` for
state (joint positions and velocities, safety flags; its getters read the latest 500 Hz packet,
no round trip),
``RTDEControlInterface`` for motion (it uploads a control script that executes servoJ/moveJ),
and ``DashboardClient`` for the pendant-level actions (unlocking a protective stop).

The servo loop is ur-rtde's own pattern — ``t0 = initPeriod(); servoJ(...); waitPeriod(t0)`` —
with the RTDE frequency set to the trajectory's rate, so every sample is one 2 ms control cycle
and the plan's timing is the robot's timing. Between samples the driver checks the link and the
safety flags; on a protective stop or emergency stop it stops streaming (the controller has
already stopped the script) and raises, on a lost link it raises, on an abort it decelerates with
``servoStop``. It never unlocks a protective stop by itself.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from hw.errors import (
    ConnectionLostError,
    DeviceUnreachableError,
    HardwareError,
    ProtectiveStopError,
    TrajectoryError,
)
from hw.protocols import (
    ExecutionProgress,
    ExecutionResult,
    ExecutionStatus,
    ProgressCallback,
    Robot,
    RobotStatus,
    check_if_already_connected,
    check_if_not_connected,
)
from hw.trajectory import JointTrajectory
from hw.ur5e.config_ur5e import UR5eConfig
from hw.vendor import import_vendor

logger = logging.getLogger(__name__)


def _rtde(module: str):
    return import_vendor(module, driver="UR5e (ur-rtde)", package="ur-rtde", extra="ur")


class UR5e(Robot):
    config_class = UR5eConfig

    def __init__(self, config: UR5eConfig):
        self.config = config
        self.name = config.name
        self._control = None
        self._receive = None
        self._dashboard = None
        self._stop_requested = threading.Event()
        self._executing = False
        self._idle = threading.Event()  # cleared while execute() runs, so close() can wait for it
        self._idle.set()
        self._protective_stop_since: float | None = None
        self._io = threading.Lock()  # the watchdog thread's kick vs. the start of a motion stream
        self._watchdog_done = threading.Event()
        self._watchdog: threading.Thread | None = None

    def __str__(self) -> str:
        return f"UR5e({self.config.name}@{self.config.host})"

    # ---------------------------------------------------------------------------- lifecycle

    @property
    def is_connected(self) -> bool:
        return (
            self._control is not None
            and self._receive is not None
            and self._control.isConnected()
            and self._receive.isConnected()
        )

    @check_if_already_connected
    def connect(self) -> None:
        rtde_control, rtde_receive = _rtde("rtde_control"), _rtde("rtde_receive")
        dashboard_client = _rtde("dashboard_client")
        host, f = self.config.host, self.config.frequency_hz
        try:
            self._receive = rtde_receive.RTDEReceiveInterface(host, f)
            self._control = rtde_control.RTDEControlInterface(host, f)
            self._dashboard = dashboard_client.DashboardClient(host)
            self._dashboard.connect()
        except RuntimeError as e:  # ur-rtde raises RuntimeError for unreachable hosts and refusals
            self.close()
            raise DeviceUnreachableError(
                f"{self} cannot connect: {e}. Check the IP, that the robot is powered on and in Remote "
                "Control mode (needed to upload the RTDE control script)"
            ) from e
        if self.config.tcp is not None:
            self._control.setTcp([*self.config.tcp.position, *self.config.tcp.rotvec])
        if self.config.payload is not None:
            mass, cog = self.config.payload
            self._control.setPayload(mass, list(cog))
        self._start_watchdog()
        logger.info("%s connected.", self)

    def _start_watchdog(self) -> None:
        """Arm ur-rtde's watchdog and kick it from a thread while no motion streams (the stream kicks
        it itself): if this process hangs, the controller stops the robot."""
        f = self.config.watchdog_min_frequency_hz
        self._control.setWatchdog(f)
        self._control.kickWatchdog()
        self._watchdog_done.clear()
        self._watchdog = threading.Thread(target=self._keep_watchdog, args=(0.25 / f,), daemon=True,
                                          name=f"{self.config.name}-watchdog")
        self._watchdog.start()

    def _keep_watchdog(self, period_s: float) -> None:
        while not self._watchdog_done.wait(period_s):
            with self._io:
                if self._executing or self._control is None:
                    continue
                try:
                    self._control.kickWatchdog()
                except RuntimeError as e:  # the link went: the controller stops by itself
                    logger.warning("%s: kicking the watchdog failed: %s", self, e)

    def close(self) -> None:
        if self._executing:  # called from another thread: stop the stream, let it end, then release
            self.stop()
            if not self._idle.wait(timeout=2.0):
                logger.error("%s: the motion did not stop within 2 s; disconnecting anyway", self)
        self._watchdog_done.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=2.0)
            self._watchdog = None
        for attr in ("_control", "_receive", "_dashboard"):
            iface = getattr(self, attr)
            if iface is None:
                continue
            try:
                if attr == "_control" and iface.isConnected():
                    iface.stopScript()
                iface.disconnect()
            except RuntimeError as e:  # already gone: nothing left to release
                logger.warning("%s: %s.disconnect() failed: %s", self, attr, e)
            setattr(self, attr, None)
        logger.info("%s closed.", self)

    # -------------------------------------------------------------------------------- state

    @check_if_not_connected
    def joint_positions(self) -> np.ndarray:
        return np.asarray(self._receive.getActualQ(), dtype=float)

    @check_if_not_connected
    def joint_velocities(self) -> np.ndarray:
        return np.asarray(self._receive.getActualQd(), dtype=float)

    def status(self) -> RobotStatus:
        if not self.is_connected:
            return RobotStatus(connected=False, q_rad=None, executing=self._executing)
        r = self._receive
        protective, emergency = bool(r.isProtectiveStopped()), bool(r.isEmergencyStopped())
        robot_mode, safety_mode = int(r.getRobotMode()), int(r.getSafetyMode())
        running = bool(self._control.isProgramRunning())
        return RobotStatus(
            connected=True,
            q_rad=np.asarray(r.getActualQ(), dtype=float),
            protective_stop=protective,
            emergency_stop=emergency,
            executing=self._executing,
            ready=running and robot_mode == 7 and not (protective or emergency),  # 7 = ROBOT_MODE_RUNNING
            detail=f"robot_mode={robot_mode} safety_mode={safety_mode} program_running={running}",
        )

    def _raise_if_faulted(self, where: str) -> None:
        """Raise if the link dropped or the robot stopped for safety (checked between samples)."""
        if not (self._receive.isConnected() and self._control.isConnected()):
            raise ConnectionLostError(f"{self}: RTDE connection lost {where}")
        if self._receive.isProtectiveStopped() or self._receive.isEmergencyStopped():
            kind = "emergency" if self._receive.isEmergencyStopped() else "protective"
            self._protective_stop_since = self._protective_stop_since or time.monotonic()
            raise ProtectiveStopError(
                f"{self} entered a {kind} stop {where}; the motion was stopped by the controller. Clear the "
                "cause, then unlock on the pendant or with unlock_protective_stop()"
            )

    # ------------------------------------------------------------------------------- motion

    @check_if_not_connected
    def execute(
        self,
        trajectory: JointTrajectory,
        progress: ProgressCallback | None = None,
        abort: threading.Event | None = None,
    ) -> ExecutionResult:
        cfg = self.config
        self._raise_if_faulted("before the motion")
        q_now = self.joint_positions()
        gap = float(np.max(np.abs(q_now - trajectory.q[0])))
        if gap > cfg.start_tolerance_rad:
            raise TrajectoryError(
                f"{self}: trajectory starts {gap:.4f} rad from the current configuration "
                f"(start_tolerance_rad {cfg.start_tolerance_rad}); move to its first sample first"
            )
        if cfg.motion == "servoj" and abs(trajectory.dt_s - cfg.dt_s) > 1e-9:
            raise TrajectoryError(
                f"{self}: trajectory dt_s {trajectory.dt_s} s must equal the servo period 1/frequency_hz "
                f"= {cfg.dt_s} s; resample it at {cfg.frequency_hz} Hz"
            )
        self._stop_requested.clear()
        self._idle.clear()
        with self._io:  # from here on only the stream uses the interface, and kicks the watchdog
            self._executing = True
        try:
            run = self._servo if cfg.motion == "servoj" else self._move_path
            return run(trajectory, progress, abort)
        finally:
            self._executing = False
            self._idle.set()

    def _aborted(self, abort: threading.Event | None) -> bool:
        return self._stop_requested.is_set() or (abort is not None and abort.is_set())

    def _result(self, status: ExecutionStatus, sent: int, traj: JointTrajectory, t0: float, late: int = 0):
        q = self.joint_positions() if self.is_connected else traj.q[sent]
        if late:
            logger.warning("%s: %d of %d control cycles overran %.1f ms (slow progress callback or a "
                           "loaded PC): those samples reached the controller late", self, late, sent,
                           traj.dt_s * 1e3)
        return ExecutionResult(status, sent, len(traj), time.perf_counter() - t0, q, late)

    def _servo(self, traj: JointTrajectory, progress, abort) -> ExecutionResult:
        cfg, ctl = self.config, self._control
        n, t_start, sent, late = len(traj), time.perf_counter(), 0, 0
        for k in range(1, n):
            if self._aborted(abort):
                ctl.servoStop(cfg.stop_deceleration_radps2)
                logger.info("%s: servo stream aborted at sample %d/%d", self, k, n)
                return self._result(ExecutionStatus.ABORTED, sent, traj, t_start, late)
            t_work = time.perf_counter()
            t_cycle = ctl.initPeriod()
            # speed and acceleration are unused by servoJ; time = one cycle
            ok = ctl.servoJ(traj.q[k].tolist(), 0.0, 0.0, traj.dt_s, cfg.servo_lookahead_time_s,
                            cfg.servo_gain)
            ctl.kickWatchdog()
            if not ok or k % cfg.status_check_every == 0:
                self._raise_if_faulted(f"at sample {k}/{n} (t={k * traj.dt_s:.3f} s)")
                if not ok:
                    raise HardwareError(f"{self}: servoJ refused sample {k} (control script not running)")
            sent = k
            if progress is not None:
                progress(ExecutionProgress(k, n, time.perf_counter() - t_start))
            late += time.perf_counter() - t_work > traj.dt_s
            ctl.waitPeriod(t_cycle)
        ctl.servoStop(cfg.stop_deceleration_radps2)
        return self._result(ExecutionStatus.COMPLETED, sent, traj, t_start, late)

    def _move_path(self, traj: JointTrajectory, progress, abort) -> ExecutionResult:
        cfg, ctl = self.config, self._control
        n, t_start = len(traj), time.perf_counter()
        step = max(1, round(cfg.movej_waypoint_spacing_s / traj.dt_s))
        idx = list(range(step, n - 1, step)) + [n - 1]
        speed = max(float(np.max(np.abs(traj.qd))), 0.05)  # leading-axis speed and acceleration
        accel = max(float(np.max(np.abs(traj.qdd))), 0.1)
        path = [[*traj.q[i].tolist(), speed, accel, cfg.movej_blend_m if i != n - 1 else 0.0] for i in idx]
        if not ctl.moveJ(path, True):
            self._raise_if_faulted("when starting the moveJ path")
            raise HardwareError(f"{self}: moveJ path of {len(path)} waypoints was refused")
        while True:
            if self._aborted(abort):
                ctl.stopJ(cfg.stop_deceleration_radps2, False)
                return self._result(ExecutionStatus.ABORTED, 0, traj, t_start)
            self._raise_if_faulted("during the moveJ path")
            ctl.kickWatchdog()
            st = ctl.getAsyncOperationProgressEx()
            if not st.isAsyncOperationRunning():
                break
            if progress is not None and st.progress() >= 0:
                k = idx[min(st.progress(), len(idx) - 1)]
                progress(ExecutionProgress(k, n, time.perf_counter() - t_start))
            time.sleep(0.01)
        return self._result(ExecutionStatus.COMPLETED, n - 1, traj, t_start)

    def stop(self) -> None:
        """Decelerate now. While :meth:`execute` streams, the stream loop stops itself (ur-rtde's
        interfaces are not used from two threads); otherwise ``stopJ`` is sent directly."""
        self._stop_requested.set()
        if not self._executing and self.is_connected:
            self._control.stopJ(self.config.stop_deceleration_radps2, False)

    @check_if_not_connected
    def unlock_protective_stop(self) -> None:
        """Unlock a protective stop after UR's mandatory 5 s and restart the control script.

        Call only once the cause is understood; the robot does not move by itself afterwards.
        """
        if not self._receive.isProtectiveStopped():
            return
        since = self._protective_stop_since or time.monotonic()
        wait = self.config.protective_stop_unlock_wait_s - (time.monotonic() - since)
        if wait > 0:
            logger.info("%s: waiting %.1f s before unlocking the protective stop", self, wait)
            time.sleep(wait)
        self._dashboard.closeSafetyPopup()
        self._dashboard.unlockProtectiveStop()
        if not self._control.reuploadScript():
            raise HardwareError(f"{self}: protective stop unlocked but the control script did not restart")
        self._protective_stop_since = None
        logger.info("%s: protective stop unlocked, control script re-uploaded.", self)
