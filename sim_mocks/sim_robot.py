"""A simulated UR5e: follows joint trajectories in real time and moves the world's shovel by FK.

It implements :class:`hw.protocols.Robot` exactly as the ur-rtde driver does (lifecycle,
precondition decorators, the same errors), so the robot agent cannot tell them apart. Each
joint sample is held for its 2 ms period on an absolute clock; every simulator step (10 ms) the
tool pose of the sample reached, from forward kinematics of the cell's UR5e model, is streamed
to the world process (`sim_mocks.world`), which moves its shovel along it — in the cell's *true*
container frame (`sim_mocks.truth`), as a real container that stands elsewhere than its cell file
says gets dug where the arm really goes. A stop, an abort and
a protective stop decelerate along the path (`sim_mocks.stopping`), as a UR does, before
``execute`` returns. Faults from the config: latency before motion, a protective stop or an
abrupt process crash after N samples.
"""

from __future__ import annotations

import logging
import os
import subprocess
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from hw.config import HardwareConfig
from hw.errors import ProtectiveStopError, TrajectoryError
from hw.kinematics import CellKinematics, load_model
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
from sim_mocks.config import SimConfig
from sim_mocks.stopping import controlled_stop
from sim_mocks.truth import true_frames
from sim_mocks.world import WorldClient, spawn_world

logger = logging.getLogger(__name__)
MOTION_BATCH = 5  # simulator steps per message to the world (50 ms of motion)


@dataclass(frozen=True)
class SimUR5eConfig:
    """The simulated arm of ``hardware``'s cell; ``spawn_world`` starts the world process on connect."""

    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    spawn_world: bool = True
    world_step_s: float = 0.01  # the world's control step: one tool pose per step


class SimUR5e(Robot):
    config_class = SimUR5eConfig
    name = "sim_ur5e"

    def __init__(self, config: SimUR5eConfig):
        self.config = config
        cell = config.hardware.cell
        # the world's container is the true one (sim_mocks.truth): a container that is not where the cell
        # says it is gets dug where the arm really goes
        true_container = true_frames(config.sim.truth, cell).base_T_container
        self._kin = CellKinematics(load_model(cell.shovel.flange_T_tool), true_container)
        self._q = np.array(config.sim.robot.start_q_rad, dtype=float)
        self._qd = np.zeros(6)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._executing = False
        self._protective_stop = False
        self._samples_total = 0  # over the connection, for fault injection
        self._world: WorldClient | None = None
        self._world_proc: subprocess.Popen | None = None
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    @check_if_already_connected
    def connect(self) -> None:
        world = self.config.sim.world
        if self.config.spawn_world:
            self._world_proc = spawn_world(world, self._kin.container_T_tool(self._q))
        self._world = WorldClient(world, process=self._world_proc)
        self._connected = True
        logger.info("%s connected (world at %s)", self, world.address)

    def close(self) -> None:
        if not self._connected:
            return
        self.stop()
        with self._lock:  # waits for a running execute to leave its loop
            self._connected = False
        if self._world is not None:
            if self._world_proc is not None:
                self._world.shutdown()
            self._world.close()
        if self._world_proc is not None:
            try:
                self._world_proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._world_proc.kill()
        logger.info("%s closed", self)

    @check_if_not_connected
    def joint_positions(self) -> np.ndarray:
        return self._q.copy()

    @check_if_not_connected
    def joint_velocities(self) -> np.ndarray:
        return self._qd.copy()

    def status(self) -> RobotStatus:
        time.sleep(self.config.sim.robot.faults.latency_s)
        return RobotStatus(
            connected=self._connected,
            q_rad=self._q.copy() if self._connected else None,
            protective_stop=self._protective_stop,
            executing=self._executing,
            ready=self._connected and not self._protective_stop,
            detail="simulated UR5e",
        )

    def stop(self) -> None:
        self._stop.set()

    def unlock_protective_stop(self) -> None:
        """Clear a (simulated) protective stop, as an operator would at the pendant."""
        self._protective_stop = False

    @check_if_not_connected
    def execute(
        self,
        trajectory: JointTrajectory,
        progress: ProgressCallback | None = None,
        abort: threading.Event | None = None,
    ) -> ExecutionResult:
        hw, faults = self.config.hardware, self.config.sim.robot.faults
        if abs(trajectory.dt_s - hw.dt_s) > 1e-12:
            raise TrajectoryError(
                f"{self}: trajectory dt_s {trajectory.dt_s} s is not the control period {hw.dt_s} s"
            )
        gap = float(np.max(np.abs(trajectory.q[0] - self._q)))
        if gap > self.config.sim.robot.start_tolerance_rad:
            raise TrajectoryError(f"{self}: trajectory starts {gap:.4f} rad from the current configuration")
        if self._protective_stop:
            raise ProtectiveStopError(f"{self} is in a protective stop; unlock it first")
        stride = int(round(self.config.world_step_s / trajectory.dt_s))
        with self._lock:
            self._stop.clear()
            self._executing = True
            try:
                time.sleep(faults.latency_s)
                return self._follow(trajectory, stride, progress, abort)
            finally:
                self._executing = False
                self._qd = np.zeros(6)

    def _follow(self, traj: JointTrajectory, stride: int, progress, abort) -> ExecutionResult:
        faults, limits = self.config.sim.robot.faults, self.config.hardware.joint_limits
        poses: list[np.ndarray] = []
        n, dt, late, sent = len(traj), traj.dt_s, 0, 0
        status, fault = ExecutionStatus.COMPLETED, None
        t0 = time.perf_counter()

        def reach(i: int, q: np.ndarray, qd: np.ndarray, last: bool) -> None:
            """Sample ``i`` of the motion's clock: the joints, and the tool pose every world step."""
            self._q, self._qd = q.copy(), qd.copy()
            if i % stride == 0 or last:
                poses.append(self._kin.container_T_tool(q))
                if len(poses) >= MOTION_BATCH:
                    self._world.send_motion(np.stack(poses))
                    poses.clear()

        def hold(i: int) -> int:
            """Wait out sample ``i``'s period on the absolute clock; 1 if it was already over."""
            wait = t0 + (i + 1) * dt - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
                return 0
            return 1

        try:
            for k in range(n):
                if self._stop.is_set() or (abort is not None and abort.is_set()):
                    status = ExecutionStatus.ABORTED
                    break
                self._samples_total += 1
                if self._samples_total == faults.crash_after_samples:
                    logger.error("%s: injected crash after %d samples", self, self._samples_total)
                    os._exit(70)
                if self._samples_total == faults.protective_stop_after_samples:
                    self._protective_stop = True
                    fault = ProtectiveStopError(f"{self}: protective stop (injected) at sample {k}")
                    break
                reach(k, traj.q[k], traj.qd[k], last=k == n - 1)
                sent = k + 1
                if progress is not None:
                    progress(ExecutionProgress(k, n, time.perf_counter() - t0))
                late += hold(k)
            if 0 < sent < n:  # stopped early: a controlled stop along the path, as a UR decelerates
                ramp = controlled_stop(
                    traj, sent - 1, self.config.sim.robot.stop_deceleration_radps2, limits.acceleration_radps2
                )
                for j in range(1, len(ramp)):
                    reach(sent - 1 + j, ramp.q[j], ramp.qd[j], last=j == len(ramp) - 1)
                    late += hold(sent - 1 + j)
        finally:
            if poses:
                self._world.send_motion(np.stack(poses))
            self._world.flush()  # the world has every pose before anyone asks it for the soil
        if fault is not None:
            raise fault
        return ExecutionResult(
            status=status,
            samples_sent=sent,
            n_samples=n,
            duration_s=time.perf_counter() - t0,
            final_q_rad=self._q.copy(),
            late_cycles=late,
        )
