"""Executions for soil identification, read from a recording (`celebi.identify.Execution`).

A bag that `celebi-agent execute --record` or the loop wrote holds what identification needs: the
height maps the camera measured (``camera/height_map``), the joint states the robot really went
through (``robot/joint_states``, 500 Hz), each request and its result (``robot/request``,
``robot/result``) and the fixed frames (``/tf_static``: base → container, flange → tool). An
execution is a skill's request (not a move to the camera-clear pose) that completed:

- its tool path: the joint states from the request to its result, resampled at the model's control
  step (linear in joint space, each sample's own stamp) and put through the UR5e's forward
  kinematics into the container frame of the bag's own frames; it starts where the tool reaches
  the skill's first waypoint (the approach from wherever the arm was is air, and may start outside
  the simulated domain);
- the height map after it: the first capture after its result;
- the height map before it: the last capture before its request, or, when the bag holds none (a
  loop's round bag starts after the previous round's capture), the one the caller passes.

The grid of the maps is not in the bag (the capture's request carries it); the caller gives it
(a task's grid, or the default 5 mm grid over the container when the map's shape is that one's).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agents.transport import messages as m
from celebi.errors import ConfigError
from celebi.perception import HeightMapGrid

#: how close (m, rad) the executed tool must come to the skill's first waypoint for the path to start
START_TOLERANCE_M = 0.003
START_TOLERANCE_RAD = 0.02


@dataclass
class _Recording:
    """What a bag holds, by bag time (ns): the recorder's clock orders the robot's and the camera's."""

    joints: list[tuple[float, np.ndarray]] = field(default_factory=list)  # (header stamp s, q)
    joint_bag_ns: list[int] = field(default_factory=list)
    maps: list[tuple[int, np.ndarray]] = field(default_factory=list)
    requests: dict[str, tuple[int, object]] = field(default_factory=dict)
    results: dict[str, tuple[int, object]] = field(default_factory=dict)
    frames: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)


def _read(bag: Path) -> _Recording:
    from rosbags.highlevel import AnyReader

    rec = _Recording()
    with AnyReader([Path(bag)], default_typestore=m.typestore()) as reader:
        for conn, t_ns, raw in reader.messages():
            topic = conn.topic
            if not (topic.endswith(("/robot/joint_states", "/camera/height_map", "/robot/request",
                                    "/robot/result")) or topic == "/tf_static"):
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            if topic.endswith("/robot/joint_states"):
                rec.joints.append((m.stamp_s(msg.header.stamp), np.asarray(msg.position, dtype=float)))
                rec.joint_bag_ns.append(t_ns)
            elif topic.endswith("/camera/height_map"):
                rec.maps.append((t_ns, m.image_heights(msg)))
            elif topic.endswith("/robot/request"):
                rec.requests[msg.request_id] = (t_ns, msg)
            elif topic.endswith("/robot/result"):
                rec.results[msg.request_id] = (t_ns, msg)
            else:
                for tf in msg.transforms:
                    frames = (tf.header.frame_id, tf.child_frame_id)
                    rec.frames[frames] = m.transform_matrix(tf.transform, f"/tf_static {' → '.join(frames)}")
    return rec


def _first_waypoint(request) -> np.ndarray:
    """The skill's first pose (container frame) of a request: its first waypoint, or, for a skill the
    robot planned itself, the packaged skill's start at the request's Θ."""
    if request.waypoints.poses:
        return m.pose_matrix(request.waypoints.poses[0], "the request's first waypoint")
    from celebi.skills import default_skill_config, make_skill

    skill = make_skill(default_skill_config(request.skill.skill))
    return skill.waypoints(np.asarray(request.skill.theta, dtype=float)).poses[0].matrix()


def _pose_gap(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    dR = a[:3, :3].T @ b[:3, :3]
    angle = float(np.arccos(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)))
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), angle


def executions_from_bag(
    bag: str | Path,
    grid: HeightMapGrid,
    dt_s: float,
    heights_before: np.ndarray | None = None,
) -> list:
    """Every completed skill execution of ``bag`` as a `celebi.identify.Execution` (module docstring);
    ``heights_before``: the soil before the first one when the bag has no capture before it. A bag
    without an execution that can be read is a `ConfigError` saying what is missing."""
    from celebi.geometry import Pose
    from celebi.identify.execution import Execution
    from hw.kinematics import CellKinematics, load_model

    bag = Path(bag)
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise ConfigError(f"dt_s must be > 0 s, got {dt_s}")
    rec = _read(bag)
    missing = [what for what, ok in (("/tf_static base → container", ("base", "container") in rec.frames),
                                     ("/tf_static flange → tool", ("flange", "tool") in rec.frames),
                                     ("robot/joint_states", bool(rec.joints)),
                                     ("camera/height_map", bool(rec.maps))) if not ok]
    if missing:
        raise ConfigError(f"{bag}: the recording has no {', '.join(missing)}; record with the agents up "
                          "(celebi-agent execute --record, or the loop's round bags)")
    kin = CellKinematics(load_model(Pose.from_matrix(rec.frames[("flange", "tool")])),
                         Pose.from_matrix(rec.frames[("base", "container")]))
    Q = m.msg_class(m.T.EXECUTE_REQUEST)
    R = m.msg_class(m.T.EXECUTE_RESULT)
    stamps = np.array([t for t, _ in rec.joints])
    q_all = np.stack([q for _, q in rec.joints])
    bag_ns = np.array(rec.joint_bag_ns)
    out, previous_after = [], heights_before
    for request_id, (t_request, req) in sorted(rec.requests.items(), key=lambda kv: kv[1][0]):
        if req.mode == Q.MODE_CLEAR or request_id not in rec.results:
            continue
        t_result, result = rec.results[request_id]
        before = [h for t, h in rec.maps if t < t_request]
        after = [h for t, h in rec.maps if t > t_result]
        if result.status != R.STATUS_COMPLETED or not after:
            continue
        start_map = before[-1] if before else previous_after
        if start_map is None:
            raise ConfigError(f"{bag}: no height map before execution {request_id} (the bag has no capture "
                              "before it): pass the soil before it")
        grid.check(start_map, "the height map before")
        grid.check(after[0], "the height map after")
        window = (bag_ns >= t_request) & (bag_ns <= t_result)
        if window.sum() < 2:
            raise ConfigError(f"{bag}: execution {request_id} has fewer than 2 joint states in the bag")
        t, q = stamps[window], q_all[window]
        times = np.arange(t[0], t[-1] + 1e-9, dt_s)
        q_s = np.stack([np.interp(times, t, q[:, j]) for j in range(q.shape[1])], axis=1)
        poses = np.stack([kin.container_T_tool(qk) for qk in q_s])
        first = _first_waypoint(req)
        gaps = np.array([_pose_gap(p, first) for p in poses])
        reached = np.flatnonzero((gaps[:, 0] < START_TOLERANCE_M) & (gaps[:, 1] < START_TOLERANCE_RAD))
        if not reached.size:
            raise ConfigError(
                f"{bag}: in execution {request_id} the tool never came within "
                f"{START_TOLERANCE_M * 1e3:.0f} mm of the skill's first waypoint (closest "
                f"{gaps[:, 0].min() * 1e3:.1f} mm): its frames are not those the request was planned in")
        poses = poses[reached[0]:]
        out.append(Execution(
            name=f"{bag.name}-{request_id}", grid=grid, heights_before=start_map, heights_after=after[0],
            tool_poses=poses, dt_s=dt_s,
            meta={"bag": str(bag), "request_id": request_id, "skill": req.skill.skill,
                  "theta": [float(v) for v in req.skill.theta], "samples_sent": int(result.samples_sent)},
        ))
        previous_after = after[0]
    if not out:
        raise ConfigError(f"{bag}: no completed skill execution with a capture after it")
    return out
