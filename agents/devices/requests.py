"""What the robot agent reads and answers: a request's path, refusals and results, the plan message.

Kept apart from the agent's threads so the rules a request must pass read in one place: a
request names a known skill and its parameters in order (then the skill's own Θ check applies:
length, finite numbers, [-1, 1]) and, if it gives one, the digest of the agent's own skill, or it
gives well-formed waypoints; anything else is a `Refusal` with an
`ExecuteAck.REFUSAL_*` code and a reason naming the field.
"""

from __future__ import annotations

import logging

import numpy as np

from agents.transport import messages as m
from celebi.errors import CelebiError
from celebi.geometry import Pose, Waypoint, WaypointPath
from celebi.skills import Skill
from hw.trajectory import JointTrajectory

logger = logging.getLogger(__name__)
MAX_WAYPOINTS = 1000  # a skill has a handful; a path of more is refused before it is decoded further


class Refusal(CelebiError, ValueError):
    """Why a request was refused: a REFUSAL_* code of ExecuteAck, a reason and the violations."""

    def __init__(self, code: int, reason: str, violations: list[str] | None = None):
        super().__init__(reason)
        self.code, self.reason, self.violations = code, reason, list(violations or [])

    def __reduce__(self):  # it travels back from the planning process
        return type(self), (self.code, self.reason, self.violations)


def request_path(req, skills: dict[str, Skill]) -> WaypointPath:
    """The container-frame path of a request; invalid content is a REFUSAL_INVALID naming the field."""
    A, Q = m.msg_class(m.T.EXECUTE_ACK), m.msg_class(m.T.EXECUTE_REQUEST)
    try:
        if req.mode == Q.MODE_SKILL:
            skill = skills.get(req.skill.skill)
            if skill is None:
                raise Refusal(
                    A.REFUSAL_INVALID, f"unknown skill {req.skill.skill!r}; known: {sorted(skills)}"
                )
            if len(req.skill.names) and list(req.skill.names) != list(skill.param_names):
                raise Refusal(
                    A.REFUSAL_INVALID,
                    f"parameter names {list(req.skill.names)} do not match the "
                    f"agent's {req.skill.skill} skill {list(skill.param_names)}",
                )
            if req.skill.config_digest and req.skill.config_digest != skill.digest():
                raise Refusal(
                    A.REFUSAL_INVALID,
                    f"skill.config_digest {req.skill.config_digest} is not the digest of the agent's "
                    f"{req.skill.skill} skill ({skill.digest()}): the sender's skill configuration or "
                    f"cell differs, so Θ would give another path; send the path as waypoints (mode "
                    f"{Q.MODE_WAYPOINTS}, `CelebiClient.skill_request`) or give the agent the same skill",
                )
            return skill.waypoints(np.asarray(req.skill.theta, dtype=float))
        if req.mode == Q.MODE_WAYPOINTS:
            if len(req.waypoints.poses) > MAX_WAYPOINTS:
                raise Refusal(A.REFUSAL_INVALID, f"waypoints has {len(req.waypoints.poses)} poses, over the "
                                                 f"{MAX_WAYPOINTS} a path may have")
            poses = [Pose.from_matrix(m.pose_matrix(p, f"waypoints.poses[{i}]"))
                     for i, p in enumerate(req.waypoints.poses)]
            stages = list(req.waypoint_stages) or [f"w{i}" for i in range(len(poses))]
            if len(stages) != len(poses):
                raise Refusal(
                    A.REFUSAL_INVALID,
                    f"waypoint_stages has {len(stages)} names for {len(poses)} waypoints",
                )
            return WaypointPath(
                "waypoints",
                tuple(Waypoint(p, s) for p, s in zip(poses, stages, strict=True)),
                req.translational_speed_mps,
                req.rotational_speed_radps,
                req.dt_s,
            )
    except CelebiError as e:
        if isinstance(e, Refusal):
            raise
        raise Refusal(A.REFUSAL_INVALID, str(e)) from e
    raise Refusal(
        A.REFUSAL_INVALID,
        f"mode must be {Q.MODE_SKILL} (skill), {Q.MODE_WAYPOINTS} (waypoints) or {Q.MODE_CLEAR} "
        f"(camera-clear pose), got {req.mode}",
    )


def refusal_ack(request_id: str, r: Refusal):
    logger.warning("refused request %s: %s", request_id or "(unreadable)", r.reason)
    fields = {"refusal": r.code, "reason": r.reason, "violations": r.violations}
    return m.make(m.T.EXECUTE_ACK, header=m.header(), request_id=request_id, **fields)


def result_msg(request_id: str, status: int, reason: str = "", violations=(), **fields):
    """The one ``ExecuteResult`` of a request; ``fields``: the execution's figures (none if refused)."""
    fields.setdefault("first_motion_delay_s", float("nan"))
    return m.make(
        m.T.EXECUTE_RESULT, header=m.header(), request_id=request_id, status=status, reason=reason,
        violations=list(violations), **fields,
    )


#: the reason of a dry run's acknowledgement and result
PLAN_ONLY_REASON = "plan only (dry run): planned and checked, not executed"


def dry_run_result(ack):
    """The result of a plan-only request that passed its checks: planned, nothing sent to the driver."""
    return result_msg(ack.request_id, m.msg_class(m.T.EXECUTE_RESULT).STATUS_PLANNED, ack.reason,
                      n_samples=ack.n_samples, planned_duration_s=ack.planned_duration_s,
                      simulated_duration_s=ack.simulated_duration_s)


def refused_result(ack):
    return result_msg(
        ack.request_id, m.msg_class(m.T.EXECUTE_RESULT).STATUS_REFUSED, ack.reason, ack.violations,
        refusal=ack.refusal,
    )


def trajectory_msg(traj: JointTrajectory):
    Pt = m.msg_class(m.T.JOINT_TRAJECTORY_POINT)
    Duration = m.msg_class(m.T.DURATION)
    points = []
    for k in range(len(traj)):
        ns = int(round(k * traj.dt_s * 1e9))
        points.append(
            Pt(
                positions=traj.q[k],
                velocities=traj.qd[k],
                accelerations=traj.qdd[k],
                effort=np.zeros(0),
                time_from_start=Duration(sec=ns // 10**9, nanosec=ns % 10**9),
            )
        )
    return m.make(
        m.T.JOINT_TRAJECTORY,
        header=m.header("base"),
        joint_names=list(traj.joint_names),
        points=points,
    )
