"""Planning off the robot agent's GIL: a worker process turns a request into a checked trajectory.

Planning a skill (Ruckig timing, IK of every 2 ms sample, the whole-solid safety check, the
trajectory message) is a few hundred milliseconds of Python. In the agent's own process it would
hold the GIL against the 500 Hz joint-state and motion loops, and a planning thread preempted by
the OS while it holds the GIL stalls them however high their priority. So requests are planned
in one worker process (`agents.devices.worker`), which reads the request's bytes, validates and plans
it from the robot's current joints, runs the safety guard, and sends back the joint samples and
the CDR of the planned trajectory. What it refuses comes back as a `Refusal` with its code,
reason and violations. The guard's last check right before the motion
(`hw.SafetyGuard.execute`) runs here too, on the very samples the agent is about to send: the
whole-solid check holds the GIL for tens of milliseconds at a time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from agents.devices.requests import Refusal, request_path, trajectory_msg
from agents.devices.worker import WorkerProcess
from agents.transport import messages as m
from agents.transport.errors import WorkerDiedError, WorkerTimeoutError
from celebi.errors import ConfigError
from celebi.geometry import Pose, Waypoint, WaypointPath
from hw.config import HardwareConfig
from hw.errors import IKError, PlanningError, TrajectoryLimitError
from hw.safety import SafetyGuard
from hw.trajectory import JointTrajectory

logger = logging.getLogger(__name__)
#: a planner call that takes longer is cut off (the worker is killed and started again): a path the
#: guard allows (max_duration_s, 60 s by default) plans in ~2 s on a loaded 2-core machine
PLAN_TIMEOUT_S = 30.0


@dataclass(frozen=True)
class CameraClear:
    """Where the tool waits while the camera captures: its pose (container frame), the joint
    configuration that reaches it (one IK solution, seeded at the hardware's home), and how fast
    the tool lifts out of the container on the way."""

    pose: Pose
    q: np.ndarray
    speed_mps: float
    speed_radps: float


def camera_clear(
    pose: Pose, speed_mps: float, speed_radps: float, hardware: HardwareConfig, model
) -> CameraClear:
    """The camera-clear pose as a joint configuration; an unreachable pose is a `ConfigError`."""
    from hw.kinematics import frame_id, se3, solve_ik

    oMclear = se3(hardware.cell.container.base_T_container) * se3(pose)
    try:
        home = np.asarray(hardware.home_q_rad)
        ik = solve_ik(model, model.createData(), home, oMclear, frame_id(model), hardware.ik)
    except IKError as e:
        raise ConfigError(f"camera_clear.pose {pose} cannot be reached from home_q_rad: {e}") from None
    return CameraClear(pose, ik.q, speed_mps, speed_radps)


@dataclass(frozen=True)
class PlannedMotion:
    """An accepted request's motion: joint samples from the robot's joints, and what the ack reports."""

    q: np.ndarray
    dt_s: float
    approach_duration_s: float
    simulated_duration_s: float
    trajectory_cdr: bytes  # trajectory_msgs/msg/JointTrajectory of ``q``, for robot/trajectory and bags


class RequestPlanner:
    """Validate, plan and safety-check execute requests for one cell (what the worker process holds)."""

    def __init__(self, hardware: HardwareConfig, clear: CameraClear):
        from celebi.skills import default_skill_config, make_skill

        self.hardware, self.clear = hardware, clear
        self.guard = SafetyGuard(hardware)
        self.data = self.guard.model.createData()
        self.skills = {k: make_skill(default_skill_config(k), hardware.cell) for k in ("excavate", "level")}

    def plan(self, payload: bytes, q_current: np.ndarray) -> PlannedMotion:
        """The motion of the request in ``payload`` from ``q_current``; a `Refusal` says why not."""
        from hw import plan_skill
        from hw.planner import plan_park

        A, Q = m.msg_class(m.T.EXECUTE_ACK), m.msg_class(m.T.EXECUTE_REQUEST)
        req = m.deserialize(payload, m.T.EXECUTE_REQUEST)
        try:
            if req.mode == Q.MODE_CLEAR:
                c = self.clear
                speeds = WaypointPath("clear", (Waypoint(c.pose, "clear"),) * 2, c.speed_mps, c.speed_radps,
                                      self.hardware.dt_s)
                traj = plan_park(q_current, c.q, speeds, self.hardware, self.guard.model, self.data)
                approach_s, simulated_s = traj.duration_s, 0.0
            else:
                path = request_path(req, self.skills)
                self._check_cost(path)
                plan = plan_skill(path, self.hardware, q_current=q_current, model=self.guard.model,
                                  data=self.data)
                traj = plan.full_trajectory()
                approach_s, simulated_s = plan.report.approach_duration_s, plan.report.simulated_duration_s
        except (IKError, TrajectoryLimitError, PlanningError) as e:
            raise Refusal(A.REFUSAL_UNPLANNABLE, f"cannot plan the path: {e}") from e
        violations = [str(v) for v in self.guard.violations(traj)]
        if violations:
            raise Refusal(A.REFUSAL_UNSAFE, "unsafe: " + "; ".join(violations), violations)
        return PlannedMotion(traj.q, traj.dt_s, approach_s, simulated_s, m.serialize(trajectory_msg(traj)))

    def _check_cost(self, path: WaypointPath) -> None:
        """Refuse what would cost too much before planning starts: a planned second costs ~28 ms and
        ~4 MB of this process, so a path longer than the guard allows is refused from its length and
        speeds (its duration at the path's speeds is a lower bound of the robot's), not after it was
        planned."""
        A = m.msg_class(m.T.EXECUTE_ACK)
        limit = self.hardware.safety.max_duration_s
        v, w = path.translational_speed_mps, path.rotational_speed_radps
        with np.errstate(over="ignore"):  # a far waypoint is an infinite duration, refused below
            at_least = sum(max(float(np.linalg.norm(dp)) / v, float(np.linalg.norm(r)) / w)
                           for dp, r in path.segments())
        if at_least > limit:
            raise Refusal(A.REFUSAL_UNSAFE,
                          f"unsafe: the path takes at least {at_least:.1f} s at its speeds, over "
                          f"safety.max_duration_s {limit:g} s (refused before planning)",
                          [f"duration {at_least:.1f} s > max_duration_s {limit:g} s"])

    def check(self, q: np.ndarray, dt_s: float) -> list:
        """`hw.SafetyGuard.violations` of the joint samples ``q`` (the ones about to be sent)."""
        return self.guard.violations(JointTrajectory(q, dt_s))


class PlannerProcess(WorkerProcess):
    """The cell's `RequestPlanner` in a worker process (`agents.devices.worker`); a worker that died is
    started again and the request it was answering refused."""

    def __init__(self, hardware: HardwareConfig, clear: CameraClear):
        super().__init__("celebi-planner", RequestPlanner, hardware, clear)

    def _call(self, method: str, *args, timeout_s: float | None = None):
        try:
            return self.call(method, *args, timeout_s=timeout_s)
        except WorkerTimeoutError as e:
            logger.error("%s; starting a new one", e)
            self.restart()
            reason = f"planning took over {timeout_s:g} s (the planning process was restarted)"
            raise Refusal(m.msg_class(m.T.EXECUTE_ACK).REFUSAL_UNPLANNABLE, reason) from None
        except WorkerDiedError:
            logger.error("the planning process died; starting a new one")
            self.restart()
            reason = "the planning process died (restarted); send the request again"
            raise Refusal(m.msg_class(m.T.EXECUTE_ACK).REFUSAL_INTERNAL, reason) from None

    def plan(self, payload: bytes, q_current: np.ndarray) -> PlannedMotion:
        return self._call("plan", payload, np.asarray(q_current, dtype=float), timeout_s=PLAN_TIMEOUT_S)

    def check(self, traj: JointTrajectory) -> list:
        """The safety guard's violations of ``traj``, computed in the worker on exactly these samples."""
        return self._call("check", traj.q, traj.dt_s, timeout_s=PLAN_TIMEOUT_S)


class WorkerCheckedGuard(SafetyGuard):
    """`hw.SafetyGuard` whose trajectory check runs in the planning process, on the samples it is
    given; the robot's state checks and the hand-over to the driver stay in the agent."""

    def __init__(self, hardware: HardwareConfig, planner: PlannerProcess, model=None):
        super().__init__(hardware, model)
        self._planner = planner

    def violations(self, traj: JointTrajectory) -> list:
        return self._planner.check(traj)
