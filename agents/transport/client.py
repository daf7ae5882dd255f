"""The client library: find the agents by liveliness, execute, stop, ask for status, capture.

A client declares its own liveliness token (``<prefix>/clients/<id>``) and names it in every
execute request, so the robot stops if the client vanishes. Results and progress arrive on
topics it subscribes to before sending anything, matched to requests by id.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import zenoh

from agents.transport import messages as m
from agents.transport.errors import (
    AgentError,
    AgentMissingError,
    AgentReplyError,
    ExecutionError,
    NoReplyError,
    RequestRefusedError,
)
from agents.transport.keys import CellKeys
from agents.transport.zenoh_config import ZenohSettings, open_session
from celebi.perception import HeightMapGrid
from celebi.skills import Skill

logger = logging.getLogger(__name__)
CDR = zenoh.Encoding.APPLICATION_CDR
ZENOH_TIMEOUT = "Timeout"  # Zenoh's own error reply to a query that got no reply in time (an agent's say why)


@dataclass(frozen=True)
class Measurement:
    """A decoded capture: height map on the requested grid, points in the camera frame, pose used."""

    heights: np.ndarray
    grid: HeightMapGrid
    points_camera: np.ndarray
    base_T_camera: np.ndarray
    pose_source: str
    timestamp_s: float
    filled_fraction: float
    msg: object


@dataclass(frozen=True)
class CameraImage:
    """A decoded camera/image reply: grey pixels (H, W) uint8, `hw.protocols.CameraIntrinsics`."""

    pixels: np.ndarray
    intrinsics: object
    pose_source: str
    timestamp_s: float


class CelebiClient:
    """A Zenoh session with a liveliness token; close it (or use ``with``)."""

    def __init__(self, settings: ZenohSettings, prefix: str, session: zenoh.Session | None = None):
        self.keys = CellKeys(prefix)
        self.id = uuid.uuid4().hex[:12]
        self._own_session = session is None
        self.session = open_session(settings) if session is None else session
        self._results: dict[str, queue.Queue] = {}
        self._progress: dict[str, Callable] = {}
        self._lock = threading.Lock()
        self._reservations = 0  # nesting depth of `reserved` blocks: only the outermost reserves and releases
        self._subs = [
            self.session.declare_subscriber(self.keys("robot/result"), self._on_result),
            self.session.declare_subscriber(self.keys("robot/progress"), self._on_progress),
            self.session.liveliness().declare_subscriber(self.keys("agents/robot"), self._on_robot_token),
        ]
        self.token_key = self.keys.client(self.id)
        self._token = self.session.liveliness().declare_token(self.token_key)

    def close(self) -> None:
        self._token.undeclare()
        for s in self._subs:
            s.undeclare()
        if self._own_session:
            self.session.close()

    def __enter__(self) -> CelebiClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ discovery

    def agents(self, timeout_s: float = 1.0) -> set[str]:
        """The kinds of agents alive now ("robot", "camera")."""
        replies = self.session.liveliness().get(self.keys.agents, timeout=timeout_s)
        return {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok is not None}

    def _alive(self, agent: str, timeout_s: float) -> bool:
        try:
            self.wait_for((agent,), timeout_s=timeout_s)
        except AgentMissingError:
            return False
        return True

    def wait_for(self, kinds=("robot", "camera"), timeout_s: float = 10.0) -> None:
        """Block until every agent kind in ``kinds`` is alive; `AgentMissingError` names the missing ones."""
        deadline = time.monotonic() + timeout_s
        while True:
            missing = set(kinds) - self.agents(timeout_s=min(1.0, timeout_s))
            if not missing:
                return
            if time.monotonic() > deadline:
                raise AgentMissingError(
                    f"no {', '.join(sorted(missing))} agent under {self.keys.prefix} after {timeout_s:.0f} s "
                    f"(start `celebi-agent {sorted(missing)[0]}`, check the prefix and the Zenoh endpoints)"
                )
            time.sleep(0.1)

    # ------------------------------------------------------------------ queries

    def _query(
        self, suffix: str, payload: bytes | None, reply_type: str, timeout_s: float, late: str = "",
        again: bool = False,
    ):
        """The reply to one query; none within ``timeout_s`` from an agent that is alive is a
        `NoReplyError` (``late``: what the caller should know then), from none a missing agent.
        A query that ends early without a reply lost its link to the agent meanwhile (Zenoh ends a
        query whose route goes); with ``again`` (a query that changes nothing, e.g. a capture) it is
        asked once more, in the time left, if the agent is back."""
        key, agent = self.keys(suffix), suffix.split("/")[0]
        t0 = time.monotonic()
        replies = self._answers(key, payload, timeout_s)
        waited = time.monotonic() - t0
        lost = not replies and waited < 0.9 * timeout_s
        if lost and again:
            try:
                self.wait_for((agent,), timeout_s=min(10.0, timeout_s - waited))
            except AgentMissingError:
                pass
            else:
                logger.warning("%s ended after %.1f s without a reply (its link dropped); again", key, waited)
                replies = self._answers(key, payload, max(1.0, timeout_s - (time.monotonic() - t0)))
        if not replies:
            # A query that outlasted its timeout by far means this process itself was stalled: its links
            # lapsed meanwhile and take seconds to come back, so the agent is looked for that long.
            stalled = time.monotonic() - t0 > 1.5 * timeout_s + 1.0
            if self._alive(agent, timeout_s=10.0 if stalled else 1.0):  # alive, but no reply: not missing
                if lost:
                    raise NoReplyError(
                        f"{key} ended after {waited:.1f} s without a reply: the link to the {agent} agent "
                        f"dropped while it worked (it is alive again), or, in a secure cell, this client's "
                        f"identity is not authorised to ask it (access control refuses such a query at "
                        f"once){late}"
                    )
                raise NoReplyError(
                    f"the {agent} agent did not answer {key} within {timeout_s:g} s; it is alive, so it is "
                    f"slow (a simulated camera waits until the simulated world has caught up with the "
                    f"robot's motion, which lags on a loaded machine), or, in a secure cell, this client's "
                    f"identity is not authorised to ask it (access control drops such a query){late}"
                )
            raise AgentMissingError(f"nothing answers {key}: is the {agent} agent running?")
        r = replies[0]
        if r.err is not None:
            raise AgentReplyError(f"{key}: {r.err.payload.to_string()}")
        return m.deserialize(r.ok.payload.to_bytes(), reply_type)

    def _answers(self, key: str, payload: bytes | None, timeout_s: float) -> list:
        """The agent's replies to a query: none when it did not answer in time (Zenoh then gives one
        error reply of its own, "Timeout") or when the query ended without one."""
        replies = list(self.session.get(key, payload=payload, encoding=CDR, timeout=timeout_s))
        return [r for r in replies if r.err is None or r.err.payload.to_string() != ZENOH_TIMEOUT]

    def robot_status(self, timeout_s: float = 2.0):
        return self._query("robot/status", None, m.T.ROBOT_STATUS, timeout_s)

    def cells(self, kinds=("robot", "camera"), timeout_s: float = 2.0) -> dict[str, dict]:
        """Per agent: the cell it runs (``digest``, ``calibrated``: calibration → date, and
        ``camera_pose_source``)."""
        import json

        return {k: json.loads(self._query(f"{k}/cell", None, m.T.STRING, timeout_s).data) for k in kinds}

    def check_same_cell(self, timeout_s: float = 2.0) -> dict[str, dict]:
        """`cells`, or an `AgentReplyError` when the robot and the camera agent run different cells
        (different frames or calibrations: restart both on the same file)."""
        cells = self.cells(timeout_s=timeout_s)
        if len({c["digest"] for c in cells.values()}) > 1:
            seen = ", ".join(f"the {k} agent {c['digest']} (calibrated: {sorted(c['calibrated']) or 'none'})"
                             for k, c in cells.items())
            raise AgentReplyError(f"the agents run different cells: {seen}; start both on the same cell "
                                  "file (--cell)")
        return cells

    def tf_static(self, agent: str, timeout_s: float = 2.0):
        return self._query(f"{agent}/tf_static", None, m.T.TF_MESSAGE, timeout_s)

    def stop(self, request_id: str = "", reason: str = "stop requested by a client", timeout_s: float = 2.0):
        """Stop the robot (any client may, owner or not; the agent logs this client as who asked)."""
        req = m.make(m.T.STOP_REQUEST, header=m.header(), request_id=request_id, reason=reason,
                     client_key=self.token_key)
        return self._query("robot/stop", m.serialize(req), m.T.ROBOT_STATUS, timeout_s)

    def reserve(self, lease_s: float = 60.0, release: bool = False, timeout_s: float = 5.0,
                agent: str = "robot"):
        """Hold ``agent`` ("robot" or "camera") for this client (``lease_s``, renewed by each of its
        requests), or with ``release`` let it go; the Reservation after. Held by another client:
        `AgentReplyError` naming it."""
        req = m.make(m.T.RESERVE_REQUEST, header=m.header(), client_key=self.token_key,
                     lease_s=float(lease_s), release=release)
        return self._query(f"{agent}/reserve", m.serialize(req), m.T.RESERVATION, timeout_s)

    @contextlib.contextmanager
    def reserved(self, lease_s: float = 60.0, renew: bool = False):
        """The robot and the camera held by this client for the block (a skill, the clear move and the
        capture: no other client's motion or capture can slip in between); released at its end, also
        on an error. Blocks nest: only the outermost reserves and releases.

        ``renew``: a thread renews both reservations every third of ``lease_s`` for as long as the block
        lasts, also while this client sends nothing (the loop's whole run, its model's optimisation
        included). They still end within the lease when this process stops or hangs, and at once when
        its token goes."""
        stop_renewing = threading.Event()
        renewer = None
        if self._reservations == 0:
            self.reserve(lease_s)
            try:
                self.reserve(lease_s, agent="camera")
            except BaseException:
                self.reserve(release=True)
                raise
            if renew:
                renewer = threading.Thread(target=self._renew_reservations, args=(lease_s, stop_renewing),
                                           name="reservation-renewer", daemon=True)
                renewer.start()
        self._reservations += 1
        try:
            yield self
        finally:
            self._reservations -= 1
            stop_renewing.set()
            if renewer is not None:
                renewer.join()
            if self._reservations == 0:
                for agent in ("camera", "robot"):
                    try:
                        self.reserve(release=True, agent=agent)
                    except AgentError as e:  # the lease, or the token's going, ends it anyway
                        logger.warning("could not release the %s: %s", agent, e)

    def _renew_reservations(self, lease_s: float, stop: threading.Event) -> None:
        while not stop.wait(lease_s / 3):
            for agent in ("robot", "camera"):
                try:
                    self.reserve(lease_s, agent=agent)
                except AgentError as e:  # e.g. the agent restarting: the next renewal tries again
                    logger.warning("could not renew the reservation of the %s: %s", agent, e)

    def measure(self, grid: HeightMapGrid, timeout_s: float = 120.0) -> Measurement:
        """Move the tool to the robot's camera-clear pose (planned and checked like any motion), then
        capture: a measurement of the soil, not of the shovel.

        The move changes nothing but where the tool waits, so when this client's link to the robot
        agent dropped during it (the robot stopped: its client vanished; or the client lost the
        robot's token) and the agent is back, it is asked once more, planned from where the arm
        stopped. The same when its acknowledgement never came (the link dropped while this client was
        stalled): once the robot is idle, the move is asked again. A skill is never sent again.

        The robot is held by this client from the move to the end of the capture (`reserved`), so no
        other client's motion lands between them."""
        with self.reserved():
            try:
                self.execute(self.request(clear=True))
            except (AgentMissingError, NoReplyError, ExecutionError) as e:
                if not isinstance(e, NoReplyError) and "vanished" not in str(e):
                    raise
                self.wait_for(("robot",), timeout_s=10.0)  # an agent that is gone stays an AgentMissingError
                self._wait_until_idle(timeout_s=60.0)  # an unacknowledged move may still be running
                logger.warning("the move to the camera-clear pose was cut off (%s); moving again", e)
                self.execute(self.request(clear=True))
            return self.capture(grid, timeout_s)

    def _wait_until_idle(self, timeout_s: float) -> None:
        """Until the robot executes nothing (polls `robot/status`); AgentReplyError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while self.robot_status(timeout_s=5.0).executing:
            if time.monotonic() > deadline:
                raise AgentReplyError(f"the robot agent is still executing after {timeout_s:g} s")
            time.sleep(0.2)

    def capture(self, grid: HeightMapGrid, timeout_s: float = 120.0,
                restart_wait_s: float = 60.0) -> Measurement:
        """A capture on ``grid``. A capture changes nothing, so a camera agent that is gone (crashed,
        restarting) is waited for, up to ``restart_wait_s``, and asked again: a loop round survives a
        camera restart. A camera still gone after that is an `AgentMissingError`."""
        try:
            return self._capture(grid, timeout_s)
        except AgentMissingError as e:
            if restart_wait_s <= 0:
                raise
            logger.warning("%s; waiting up to %.0f s for the camera agent to come back", e, restart_wait_s)
            self.wait_for(("camera",), timeout_s=restart_wait_s)
            return self._capture(grid, timeout_s)

    def _capture(self, grid: HeightMapGrid, timeout_s: float) -> Measurement:
        req = m.make(
            m.T.CAPTURE_REQUEST,
            header=m.header(),
            request_id=uuid.uuid4().hex[:12],
            origin_x_m=grid.origin[0],
            origin_y_m=grid.origin[1],
            cell_size_m=grid.cell_size,
            nx=grid.shape[0],
            ny=grid.shape[1],
            client_key=self.token_key,
        )
        cap = self._query("camera/capture", m.serialize(req), m.T.CAPTURE, timeout_s, again=True)
        heights = m.image_heights(cap.height_map)
        return Measurement(
            heights=grid.check(heights),
            grid=grid,
            points_camera=m.cloud_points(cap.cloud),
            base_T_camera=m.pose_matrix(cap.camera_pose.pose),
            pose_source=cap.pose_source,
            timestamp_s=m.stamp_s(cap.header.stamp),
            filled_fraction=cap.filled_fraction,
            msg=cap,
        )

    def image(self, timeout_s: float = 60.0) -> CameraImage:
        """A grey image of the camera (hand-eye calibration) with its intrinsics, wherever the tool is."""
        req = m.make(m.T.CAPTURE_REQUEST, header=m.header(), request_id=uuid.uuid4().hex[:12], nx=1, ny=1,
                     cell_size_m=0.01, client_key=self.token_key)
        msg = self._query("camera/image", m.serialize(req), m.T.CALIBRATION_IMAGE, timeout_s, again=True)
        return CameraImage(m.image_pixels(msg.image), m.info_intrinsics(msg.info), msg.pose_source,
                           m.stamp_s(msg.header.stamp))

    # ------------------------------------------------------------------ execution

    def skill_request(self, skill: Skill, theta, request_id: str | None = None, plan_only: bool = False):
        """An ExecuteRequest for the path of *this* ``skill`` at Θ — the one a model of it predicted —
        as waypoints (the robot plans and checks them like any path), with the skill's name, Θ and
        digest for the record: a skill whose configuration or cell differs from the robot's own is
        executed as the client knows it, not as the robot would rebuild it."""
        return self.request(skill.name, theta, skill.param_names, path=skill.waypoints(theta),
                            request_id=request_id, digest=skill.digest(), plan_only=plan_only)

    def request(
        self, skill: str = "", theta=None, names=(), path=None, request_id: str | None = None, clear=False,
        digest: str = "", plan_only: bool = False,
    ):
        """An ExecuteRequest for a skill at Θ (planned by the robot's own skill, which refuses a
        ``digest`` that is not its own), for an explicit `WaypointPath` (``path``), or with ``clear``
        for the move to the robot agent's camera-clear pose; ``plan_only``: a dry run (planned,
        checked and published, never executed: its result is ``STATUS_PLANNED``)."""
        Q = m.msg_class(m.T.EXECUTE_REQUEST)
        poses = [m.pose_msg(p.matrix()) for p in path.poses] if path is not None else []
        mode = Q.MODE_CLEAR if clear else Q.MODE_WAYPOINTS if path is not None else Q.MODE_SKILL
        return m.make(
            m.T.EXECUTE_REQUEST,
            header=m.header(),
            request_id=request_id or uuid.uuid4().hex[:12],
            client_key=self.token_key,
            mode=mode,
            skill=m.make(
                m.T.SKILL_PARAMS,
                skill=skill,
                names=list(names),
                theta=np.asarray([] if theta is None else theta, dtype=float),
                config_digest=digest,
            ),
            waypoints=m.make(m.T.POSE_ARRAY, header=m.header("container"), poses=poses),
            waypoint_stages=[w.stage for w in path.waypoints] if path is not None else [],
            translational_speed_mps=path.translational_speed_mps if path is not None else 0.0,
            rotational_speed_radps=path.rotational_speed_radps if path is not None else 0.0,
            dt_s=path.dt_s if path is not None else 0.0,
            plan_only=plan_only,
        )

    def submit(self, req, on_progress: Callable | None = None, timeout_s: float = 10.0):
        """Send ``req``; return its ExecuteAck. A refusal raises `RequestRefusedError` (its ``ack``)."""
        results: queue.Queue = queue.Queue()
        with self._lock:
            self._results[req.request_id] = results
            if on_progress is not None:
                self._progress[req.request_id] = on_progress
        late = (
            f"; request {req.request_id} was not sent again, but the agent may still accept and execute "
            "it: its result comes on robot/result (stop it with `stop` and its id)"
        )
        try:
            ack = self._query("robot/execute", m.serialize(req), m.T.EXECUTE_ACK, timeout_s, late)
        except BaseException:
            self._forget(req.request_id)
            raise
        if not ack.accepted:
            self._forget(req.request_id)
            raise RequestRefusedError(ack)
        return ack

    def wait_result(self, request_id: str, timeout_s: float, plan_only: bool = False):
        """The ExecuteResult of an accepted request (raises `ExecutionError` unless it completed, or
        for a ``plan_only`` request, unless it was planned)."""
        with self._lock:
            results = self._results.get(request_id)
        if results is None:
            raise KeyError(f"no pending request {request_id}")
        try:
            result = results.get(timeout=timeout_s)
        except queue.Empty:
            raise ExecutionError(
                None, f"no result for request {request_id} within {timeout_s:.0f} s"
            ) from None
        finally:
            self._forget(request_id)
        if result is None:
            raise AgentMissingError(
                f"the robot agent vanished while executing request {request_id}; "
                "the robot's state is unknown: check it before the next request"
            )
        R = m.msg_class(m.T.EXECUTE_RESULT)
        if result.status != (R.STATUS_PLANNED if plan_only else R.STATUS_COMPLETED):
            raise ExecutionError(result, f"request {request_id} did not complete: {result.reason}")
        return result

    def execute(self, req, on_progress: Callable | None = None, timeout_s: float | None = None):
        """Submit ``req`` and wait for its result: (ack, result)."""
        ack = self.submit(req, on_progress)
        wait = timeout_s if timeout_s is not None else ack.planned_duration_s + 30.0
        return ack, self.wait_result(req.request_id, wait, plan_only=bool(req.plan_only))

    def _forget(self, request_id: str) -> None:
        with self._lock:
            self._results.pop(request_id, None)
            self._progress.pop(request_id, None)

    def _on_result(self, sample: zenoh.Sample) -> None:
        try:
            msg = m.deserialize(sample.payload.to_bytes(), m.T.EXECUTE_RESULT)
        except m.MessageError as e:
            logger.warning("ignoring a malformed result: %s", e)
            return
        with self._lock:
            q = self._results.get(msg.request_id)
        if q is not None:
            q.put(msg)

    def _on_robot_token(self, sample: zenoh.Sample) -> None:
        """The robot agent's token went (a crash, a lost link): no result will come for what it ran."""
        if sample.kind == zenoh.SampleKind.DELETE:
            with self._lock:
                pending = list(self._results.values())
            for q in pending:
                q.put(None)

    def _on_progress(self, sample: zenoh.Sample) -> None:
        try:
            msg = m.deserialize(sample.payload.to_bytes(), m.T.EXECUTE_PROGRESS)
        except m.MessageError:
            return
        with self._lock:
            cb = self._progress.get(msg.request_id)
        if cb is not None:
            cb(msg)
