"""The robot agent: a `hw.protocols.Robot` (UR5e or simulated) behind Zenoh.

Safety is this agent's job, not the caller's. An execute request is decoded and validated
(message version, request id, a live client token, a ready robot), then validated further (Θ
length and range, finite numbers, or well-formed waypoints), planned through `hw.plan_skill`
from the robot's current configuration and checked by `hw.SafetyGuard` in the planning process
(`agents.devices.planning`) before it is accepted; a request that fails any of that is refused with the
reason and never reaches the driver, and `hw.SafetyGuard.execute` checks the trajectory once
more right before it runs. One execution at a time: a request while busy is refused, not queued.
The robot stops on ``stop``, when the client that started the execution loses its liveliness
token, and before the agent shuts down.

Threads: Zenoh's threads only enqueue (channel handlers, also for the clients' liveliness); one
thread answers execute requests (it waits for the planning process), one each answers status,
stop and tf_static queries, one watches the clients, one runs the motion, and two publish joint
states on absolute deadlines (default 500 Hz, `agents.devices.realtime.Deadlines`) for as long as the
agent runs: a primary and, pinned to another CPU, a standby that serves the deadlines its
primary's CPU slept through (a virtual machine's host stalls one CPU at a time). Every one of them
runs SCHED_FIFO where allowed — the motion and joint-state threads at ``realtime_priority``, the
others one below — because a thread of the normal scheduler that the OS preempts while it holds
the GIL stalls the real-time ones for as long as it waits for a CPU (tens of milliseconds on a
loaded machine). What holds the GIL for long runs elsewhere: planning and the safety guard's
checks in the planning process, the message codecs' compile at start (`Agent.start`). The 500 Hz
threads do little Python per sample (joint states are patched CDR templates).
"""

from __future__ import annotations

import gc
import logging
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import zenoh

from agents.devices.config import RobotAgentConfig
from agents.devices.ownership import client_key_problem
from agents.devices.planning import PlannerProcess, WorkerCheckedGuard, camera_clear
from agents.devices.realtime import Deadlines, make_process_threads_realtime, pin_current_thread, standby_cpus
from agents.devices.requests import (
    MAX_WAYPOINTS,
    PLAN_ONLY_REASON,
    Refusal,
    dry_run_result,
    refusal_ack,
    refused_result,
    result_msg,
)
from agents.devices.serving import CDR, Agent, answer_queries, payload_of
from agents.transport import messages as m
from hw.config import HardwareConfig
from hw.errors import ConnectionLostError, HardwareError, ProtectiveStopError, SafetyViolation
from hw.kinematics import CellKinematics, load_model
from hw.protocols import ExecutionProgress, ExecutionStatus, Robot
from hw.trajectory import JointTrajectory
from hw.ur5e_description import JOINT_NAMES

logger = logging.getLogger(__name__)
STREAMS = ("joint_states", "tf")  # on a priority of their own, dropped rather than queued under congestion
# Python hands the GIL over every 5 ms by default; the 500 Hz joint-state and control loops need
# it back within a fraction of their 2 ms period. Measured while planning (the serving thread's
# Python holds the GIL): the publisher waited up to 1.1 ms for it at 0.5 ms, 0.5-0.7 ms at 0.1 ms,
# no less at 0.05 ms (the rest is the holder's C calls and the hand-over).
GIL_SWITCH_INTERVAL_S = 0.0001
# A standby joint-state thread wakes this fraction of a period after each deadline and serves it
# when the primary has not (its CPU stalled): late by this much instead of by the stall.
STANDBY_OFFSET = 0.25


def _qos(topic: str) -> dict:
    """Zenoh QoS of a robot topic. Streams: REAL_TIME priority — Zenoh queues each priority apart, so
    a sample never waits behind the fragments of a plan — and DROP, never blocking the 500 Hz
    publisher; not express, so samples a stalled link holds back share a batch (express: one batch
    each, and with Zenoh's 2 batches per priority queue the third waits 1 ms and is dropped — measured:
    a sample lost at both subscribers in each window while the publisher had no gap). Requests,
    plans, progress and results: default priority, BLOCK (never shed)."""
    cc = zenoh.CongestionControl
    if topic in STREAMS:
        return {"priority": zenoh.Priority.REAL_TIME, "congestion_control": cc.DROP, "express": False}
    return {"congestion_control": cc.BLOCK}


#: what an execute request may hold: refused before it is decoded or planned
MAX_REQUEST_BYTES = 256 * 1024


@dataclass
class _Job:
    """A request from the moment it is taken (planning) until its result: registered before its
    client is checked, so a client whose token goes at any moment after that aborts it."""

    request_id: str
    client_key: str
    received_at: float
    abort: threading.Event
    trajectory: JointTrajectory | None = None  # None while it is planned
    planned_duration_s: float = float("nan")
    simulated_duration_s: float = float("nan")
    stop_reason: str = ""
    first_motion_at: float | None = None
    samples_sent: int = 0


class _StoppedBeforeMotion(Exception):
    """An accepted job aborted before its first sample (its client went, or a stop came)."""


class RobotAgent(Agent):
    """Serve one robot on a Zenoh session (``start`` … ``close``; or use as a context manager)."""

    kind = "robot"

    def __init__(self, config: RobotAgentConfig, robot: Robot, hardware: HardwareConfig, session):
        super().__init__(config, robot, hardware, session)
        self.robot = robot
        c = config.camera_clear
        model = load_model(hardware.cell.shovel.flange_T_tool)
        clear = camera_clear(c.pose, c.speed_mps, c.speed_radps, hardware, model)
        self.planner = PlannerProcess(hardware, clear)
        self.guard = WorkerCheckedGuard(hardware, self.planner, model)  # the check right before execution
        self.kin = CellKinematics(model, hardware.cell.container.base_T_container)
        self.rt_priority = config.realtime_priority
        self.service_priority = max(1, self.rt_priority - 1) if self.rt_priority else 0
        self.joint_states = Deadlines(1.0 / config.joint_state_rate_hz)
        self._lock = threading.Lock()  # guards _job
        self._job: _Job | None = None
        self._job_thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle

    def declare(self) -> None:
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        self.planner.start()
        s, k = self.session, self.keys
        self.pub = {
            name: self._declare(s.declare_publisher(k(f"robot/{name}"), encoding=CDR, **_qos(name)))
            for name in ("joint_states", "tf", "request", "trajectory", "progress", "result")
        }
        for i, cpu in enumerate(standby_cpus()):
            offset_s = i * STANDBY_OFFSET * self.joint_states.period_s
            self._spawn(self._publish_joint_states, cpu, offset_s, priority=self.rt_priority, loop=True)
        self._execute_q = self._queryable("robot/execute")
        self._execute_thread = self._spawn(
            answer_queries, self._execute_q, self._execute, priority=self.service_priority
        )
        for suffix, answer in (
            ("robot/status", lambda _: m.serialize(self.status_msg())),
            ("robot/stop", self._answer_stop),
            ("robot/reserve", self._answer_reserve),
            ("robot/tf_static", lambda _: m.serialize(self.tf_static())),
        ):
            self._spawn(answer_queries, self._queryable(suffix, 64), answer, priority=self.service_priority)
        self._declare_client_watch()
        if self.rt_priority:
            self._spawn(self._keep_zenoh_threads_realtime, priority=self.service_priority, loop=True)
        gc.freeze()  # what exists now is long-lived: later collections need not scan it

    def _before_close(self) -> None:
        """Take no more requests and let one in flight finish (it sees ``_closing`` and is refused, or
        it has started); then stop a moving robot (its result says why), while the rest is declared."""
        self._declared.remove(self._execute_q)
        self._execute_q.undeclare()
        self._execute_thread.join(timeout=60)
        with self._lock:
            job = self._job
        if job is not None:
            self._abort(job, "the robot agent is shutting down")
            if self._job_thread is not None:
                self._job_thread.join(timeout=10)

    def close(self) -> None:
        super().close()
        self.planner.close()

    def _keep_zenoh_threads_realtime(self) -> None:
        """Zenoh's own threads SCHED_FIFO too (below the agent's), also those it starts later (its
        runtimes start when first used): a put waits on them, and one of them preempted while it
        holds the transmission pipeline blocks the 500 Hz publisher's put (measured at load 11: puts
        blocked up to 10 ms with Zenoh's threads on the normal scheduler, ≤ 0.5 ms with them FIFO)."""
        priority = max(1, self.service_priority - 1)
        while True:
            make_process_threads_realtime(priority)
            if self._closing.wait(1.0):
                return

    # ------------------------------------------------------------------ joint states and tf

    def _publish_joint_states(self, cpu: int | None, offset_s: float) -> None:
        """One of the joint-state threads, pinned to ``cpu``: it serves each deadline it wakes for
        first (the primary at the deadline, a standby ``offset_s`` after it) with the robot's joints
        read then, and tf every ``tf_rate_hz``. Each thread has its own CDR templates."""
        pin_current_thread(cpu)
        clock = self.joint_states
        tf_every = max(1, round(self.config.joint_state_rate_hz / self.config.tf_rate_hz))
        joint_states = m.joint_state_template(list(JOINT_NAMES))
        flange = m.transform_template("base", "flange")
        while not self._closing.is_set():
            if (cycle := clock.wait(offset_s)) is None:
                continue
            try:
                q, qd = self.robot.joint_positions(), self.robot.joint_velocities()
            except (ConnectionError, HardwareError) as e:
                logger.warning("joint states paused: %s", e)
                self._closing.wait(0.1)
                clock.restart()
                continue
            now = time.time()
            self.pub["joint_states"].put(joint_states.encode(now, position=q, velocity=qd))
            if cycle % tf_every == 0:
                T = self.kin.base_T_flange(q)
                xyzw = pin.Quaternion(T[:3, :3]).coeffs()
                self.pub["tf"].put(flange.encode(now, translation=T[:3, 3], rotation=xyzw))

    def tf_static(self):
        bMc = self.hardware.cell.container.base_T_container.matrix()
        fMt = self.hardware.cell.shovel.flange_T_tool.matrix()
        return m.tf_message(
            [m.transform_stamped("base", "container", bMc), m.transform_stamped("flange", "tool", fMt)]
        )

    # ------------------------------------------------------------------ status, stop, clients

    def status_msg(self):
        st = self.robot.status()
        with self._lock:
            job = self._job
        owner = self.ownership.owner()
        js = self.joint_states
        return m.make(
            m.T.ROBOT_STATUS,
            header=m.header("base"),
            agent=str(self.robot),
            connected=st.connected,
            ready=st.ready,
            executing=job is not None,
            protective_stop=st.protective_stop,
            emergency_stop=st.emergency_stop,
            request_id=job.request_id if job else "",
            q=np.asarray(st.q_rad if st.q_rad is not None else [], dtype=float),
            detail=st.detail,
            owner=owner.client_key if owner else "",
            owner_lease_left_s=owner.left_s() if owner else 0.0,
            joint_states_published=js.cycles,
            joint_states_missed=js.missed,
            joint_states_max_late_s=js.max_late_s,
        )

    def _answer_stop(self, query: zenoh.Query) -> bytes:
        req = m.deserialize(payload_of(query), m.T.STOP_REQUEST)
        who = req.client_key or "a client that did not say who it is"
        logger.warning("stop requested by %s (request %r): %s", who, req.request_id or "any", req.reason)
        self.stop(req.request_id, f"{req.reason or 'stop requested'} (by {who})")
        return m.serialize(self.status_msg())

    def stop(self, request_id: str = "", reason: str = "stop requested") -> bool:
        """Stop the running execution (any when ``request_id`` is empty); True if one was stopped."""
        with self._lock:
            job = self._job
        if job is None or (request_id and request_id != job.request_id):
            return False
        self._abort(job, reason)
        return True

    def _abort(self, job: _Job, reason: str) -> None:
        job.stop_reason = job.stop_reason or reason
        job.abort.set()
        self.robot.stop()
        logger.warning("stopping request %s: %s", job.request_id, reason)

    def _client_gone(self, key: str) -> None:
        """A client's token went: its reservation ends, and the running execution stops if it is its."""
        super()._client_gone(key)
        with self._lock:
            job = self._job
        if job is not None and key == job.client_key:
            self._abort(job, f"client {job.client_key} vanished (its liveliness token went away)")

    # ------------------------------------------------------------------ execute

    def _execute(self, query: zenoh.Query) -> bytes:
        """The ack of an execute request; an accepted one starts moving, a refused one gets its result."""
        received = time.perf_counter()
        payload = payload_of(query)
        request_id = ""
        job = None
        try:
            if len(payload) > MAX_REQUEST_BYTES:
                raise Refusal(m.msg_class(m.T.EXECUTE_ACK).REFUSAL_INVALID,
                              f"the request has {len(payload)} bytes, over the {MAX_REQUEST_BYTES} an "
                              f"execute request may have ({MAX_WAYPOINTS} waypoints: "
                              f"~{MAX_WAYPOINTS * 70} B)")
            if payload:
                self.pub["request"].put(payload)
            req = m.deserialize(payload, m.T.EXECUTE_REQUEST, check_version=False)
            request_id = req.request_id
            m.check_version_of(req)
            job, ack = self._accept(req, payload, received)
        except Refusal as r:
            ack = refusal_ack(request_id, r)
        except m.MessageError as e:
            ack = refusal_ack(request_id, Refusal(m.msg_class(m.T.EXECUTE_ACK).REFUSAL_INVALID, str(e)))
        except Exception as e:  # a bug must refuse the request, not kill the serving thread
            logger.exception("internal error on request %s", request_id)
            reason = f"internal error: {type(e).__name__}: {e}"
            ack = refusal_ack(request_id, Refusal(m.msg_class(m.T.EXECUTE_ACK).REFUSAL_INTERNAL, reason))
        if job is None:  # refused, or a dry run: nothing moves
            self._publish_result(dry_run_result(ack) if ack.accepted else refused_result(ack))
        else:
            self._job_thread = self._spawn(self._run, job, priority=self.rt_priority)
        return m.serialize(ack)

    def _accept(self, req, payload: bytes, received: float):
        """Take the request (it holds the robot from now on), check its client, plan, check the client
        again; the ack of the accepted job, or a `Refusal` (the robot is free again then)."""
        A = m.msg_class(m.T.EXECUTE_ACK)
        if not req.request_id:
            raise Refusal(A.REFUSAL_INVALID, "request_id must not be empty")
        self._check_client_key(req.client_key)
        job = _Job(req.request_id, req.client_key, received, threading.Event())
        with self._lock:
            if self._closing.is_set():
                raise Refusal(A.REFUSAL_NOT_READY, "the robot agent is shutting down")
            if self._job is not None:
                doing = "planning" if self._job.trajectory is None else "executing"
                raise Refusal(
                    A.REFUSAL_BUSY,
                    f"busy: {doing} request {self._job.request_id}; one execution "
                    "at a time (stop it, or wait for its result)",
                )
            held = self.ownership.held_by_other(req.client_key)  # the owner's own request renews it
            if held:
                raise Refusal(A.REFUSAL_BUSY, f"reserved: {held}")
            self._job = job  # before the client check: its token going from now on aborts the job
        try:
            self._check_client_alive(job)
            st = self.robot.status()
            if not st.ready or st.protective_stop or st.emergency_stop:
                raise Refusal(
                    A.REFUSAL_NOT_READY,
                    f"robot not ready (protective stop: {st.protective_stop}, "
                    f"emergency stop: {st.emergency_stop}, {st.detail})",
                )
            motion = self.planner.plan(payload, self.robot.joint_positions())
            self._check_client_alive(job)  # again, right before the motion may start
            traj = JointTrajectory(motion.q, motion.dt_s)
            with self._lock:
                if self._closing.is_set():  # it began before the shutdown: it must not start moving now
                    raise Refusal(A.REFUSAL_NOT_READY, "the robot agent is shutting down")
                if job.abort.is_set():
                    raise Refusal(A.REFUSAL_INVALID, f"stopped before it moved: {job.stop_reason}")
                job.trajectory, job.planned_duration_s = traj, traj.duration_s
                job.simulated_duration_s = motion.simulated_duration_s
        except BaseException:
            with self._lock:
                if self._job is job:
                    self._job = None
            raise
        self.pub["trajectory"].put(motion.trajectory_cdr)
        if req.plan_only:
            return None, self._dry_run(job, traj, motion)
        ack = m.make(
            m.T.EXECUTE_ACK,
            header=m.header(),
            request_id=req.request_id,
            accepted=True,
            refusal=A.REFUSAL_NONE,
            planned_duration_s=traj.duration_s,
            approach_duration_s=motion.approach_duration_s,
            simulated_duration_s=motion.simulated_duration_s,
            n_samples=len(traj),
        )
        logger.info("accepted request %s: %d samples (%.2f s)", req.request_id, len(traj), traj.duration_s)
        return job, ack

    def _dry_run(self, job: _Job, traj: JointTrajectory, motion):
        """A plan-only request: the execution's own trajectory check (`hw` safety, in the planning
        process), then the robot is free again; nothing is sent to the driver. Its ack, accepted
        when the check passed; its result (`_execute` publishes it) says it was not executed."""
        A = m.msg_class(m.T.EXECUTE_ACK)
        try:
            violations = self.guard.violations(traj)
        finally:
            self._release(job)
        if violations:
            raise Refusal(A.REFUSAL_UNSAFE, f"unsafe: {len(violations)} check(s) failed (dry run)",
                          [str(v) for v in violations])
        logger.info("dry run %s: %d samples (%.2f s) planned and checked, not executed", job.request_id,
                    len(traj), traj.duration_s)
        return m.make(
            m.T.EXECUTE_ACK, header=m.header(), request_id=job.request_id, accepted=True,
            refusal=A.REFUSAL_NONE, reason=PLAN_ONLY_REASON, planned_duration_s=traj.duration_s,
            approach_duration_s=motion.approach_duration_s, simulated_duration_s=motion.simulated_duration_s,
            n_samples=len(traj))

    def _release(self, job: _Job) -> None:
        """The robot is free again after ``job`` (run, or planned only); its owner's reservation is
        renewed, since its sequence goes on from here (the clear move, the capture)."""
        with self._lock:
            if self._job is job:
                self._job = None
        self.ownership.renew(job.client_key)

    def _check_client_key(self, client_key: str, what: str = "client_key") -> None:
        """The request must name exactly one client token of this cell: ``<prefix>/clients/<id>``, the
        id without wildcards — a wildcard would match any live client and watch none."""
        problem = client_key_problem(self.keys.prefix, client_key, what)
        if problem:
            raise Refusal(m.msg_class(m.T.EXECUTE_ACK).REFUSAL_INVALID, problem)

    def _check_client_alive(self, job: _Job) -> None:
        """The robot must be able to see its client go: its token must be alive, and must not have
        gone since the job was taken (the client watcher then aborted it)."""
        A = m.msg_class(m.T.EXECUTE_ACK)
        if job.abort.is_set():
            raise Refusal(A.REFUSAL_INVALID, f"stopped before it moved: {job.stop_reason}")
        if not self._token_alive(job.client_key) or job.abort.is_set():
            raise Refusal(
                A.REFUSAL_INVALID,
                f"client token {job.client_key} is not alive; declare it first (and keep it) so the "
                "robot stops if the client vanishes",
            )

    def _run(self, job: _Job) -> None:
        R = m.msg_class(m.T.EXECUTE_RESULT)
        every = max(1, round(1.0 / (self.config.progress_rate_hz * job.trajectory.dt_s)))

        def progress(p: ExecutionProgress) -> None:
            if job.first_motion_at is None:
                job.first_motion_at = time.perf_counter()
            job.samples_sent = p.sample_index + 1  # what the driver took, also if it then fails
            if p.sample_index % every == 0 or p.sample_index == p.n_samples - 1:
                msg = m.make(
                    m.T.EXECUTE_PROGRESS,
                    header=m.header(),
                    request_id=job.request_id,
                    sample_index=p.sample_index,
                    n_samples=p.n_samples,
                    elapsed_s=p.elapsed_s,
                    fraction=p.fraction,
                )
                self.pub["progress"].put(m.serialize(msg))

        status, reason, violations = R.STATUS_FAILED, "", []
        result = None
        try:
            if job.abort.is_set():  # stopped between its acceptance and this thread's start
                raise _StoppedBeforeMotion(job.stop_reason or "stopped")
            result = self.guard.execute(self.robot, job.trajectory, progress=progress, abort=job.abort)
            if result.status == ExecutionStatus.COMPLETED:
                status = R.STATUS_COMPLETED
            else:
                status, reason = R.STATUS_ABORTED, job.stop_reason or "stopped"
        except _StoppedBeforeMotion as e:
            status, reason = R.STATUS_ABORTED, str(e)
        except SafetyViolation as e:
            reason, violations = f"unsafe at execution: {e}", [str(v) for v in e.violations]
        except (ProtectiveStopError, ConnectionLostError, HardwareError, ValueError) as e:
            reason = f"{type(e).__name__}: {e}"
        finally:
            self._release(job)
        q = self.robot.joint_positions() if self.robot.is_connected else np.zeros(0)
        delay = (job.first_motion_at - job.received_at) if job.first_motion_at is not None else float("nan")
        done = result_msg(
            job.request_id,
            status,
            reason,
            violations,
            samples_sent=result.samples_sent if result else job.samples_sent,
            n_samples=len(job.trajectory),
            duration_s=result.duration_s if result else 0.0,
            planned_duration_s=job.planned_duration_s,
            simulated_duration_s=job.simulated_duration_s,
            first_motion_delay_s=delay,
            late_cycles=result.late_cycles if result else 0,
            final_q=np.asarray(q, dtype=float),
        )
        self._publish_result(done)

    def _publish_result(self, msg) -> None:
        self.pub["result"].put(m.serialize(msg))
        logger.info("result of %s: status %d %s", msg.request_id, msg.status, msg.reason)
