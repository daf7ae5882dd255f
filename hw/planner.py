"""Skill waypoints → a limit-checked joint trajectory at the controller rate, with a report.

The pipeline of the hardware layer in one call, :func:`plan_skill`:

1. Ruckig-time the straight segments between the waypoints (container frame, :mod:`hw.cartesian`);
2. sample at ``HardwareConfig.control_rate_hz`` and map each tool pose to the robot base
   (``base_T_container`` from the cell);
3. solve IK per sample on one branch (:mod:`hw.path_ik`), seeded at the robot's configuration;
4. check joint speed and acceleration limits on the result (:mod:`hw.trajectory`); if only the
   accelerations are too high, re-plan with gentler Cartesian ramps (reported as
   ``acceleration_scale``; the cruise speeds, and so the comparison with the simulator, stay);
5. report the executed duration next to the simulator's fixed-velocity duration, and the largest
   deviation of the resulting tool motion (FK of the joint samples) from the straight segments.

Safety checks (:mod:`hw.safety`) run separately, at execution, on whatever is about to be sent.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from celebi.geometry import Pose, WaypointPath
from hw.cartesian import CartesianTrajectory, plan_cartesian, plan_waypoint_path
from hw.config import CartesianConfig, HardwareConfig
from hw.kinematics import forward_kinematics, frame_id, load_model, se3, solve_ik
from hw.path_ik import solve_path_ik
from hw.trajectory import JointTrajectory, check_limits, limit_violations, plan_joint_move


@dataclass(frozen=True)
class PlanReport:
    skill: str
    duration_s: float  # the skill's joint trajectory on the robot
    simulated_duration_s: float  # the simulator's control sequence at its fixed velocities
    approach_duration_s: float  # from the current configuration to the skill's start (lift, move, descend)
    max_position_deviation_m: float  # tool position (FK of the joint samples) from the straight segments
    max_rotation_deviation_rad: float  # tool orientation from the planned geodesic
    max_joint_speed_ratio: float  # largest |q̇| / limit over joints and samples
    max_joint_acceleration_ratio: float
    max_tcp_speed_mps: float
    n_samples: int
    acceleration_scale: float  # factor applied to the Cartesian acceleration and jerk limits (1: none)
    planning_time_s: float  # all of plan_skill, of which:
    smoothing_time_s: float  # Ruckig timing and sampling of the Cartesian path
    ik_time_s: float  # IK of every sample

    def summary(self) -> str:
        scaled = ""
        if self.acceleration_scale < 1:
            scaled = f", Cartesian accel./jerk scaled ×{self.acceleration_scale:.2f}"
        return (
            f"{self.skill}: robot {self.duration_s:.3f} s vs simulator {self.simulated_duration_s:.3f} s "
            f"(+approach {self.approach_duration_s:.3f} s), {self.n_samples} samples, deviation "
            f"{self.max_position_deviation_m * 1e6:.3f} µm / "
            f"{np.degrees(self.max_rotation_deviation_rad):.2e}°, "
            f"joint speed {100 * self.max_joint_speed_ratio:.1f}% / accel "
            f"{100 * self.max_joint_acceleration_ratio:.1f}% of limits{scaled}, planned in "
            f"{self.planning_time_s * 1e3:.1f} ms"
        )


@dataclass(frozen=True)
class RobotPlan:
    """The robot's plan of a container-frame path: its Cartesian timing, the joint trajectory and the
    approach to its start (not `celebi.skills.SkillPlan`, which is Θ turned into stages)."""

    path: WaypointPath
    cartesian: CartesianTrajectory
    trajectory: JointTrajectory  # the skill itself, starting at the first waypoint
    approach: JointTrajectory | None  # from the given current configuration to the start, if needed
    report: PlanReport

    def full_trajectory(self) -> JointTrajectory:
        """Approach (if any) followed by the skill: what a robot at ``q_current`` executes."""
        return self.trajectory if self.approach is None else self.approach.then(self.trajectory)


MAX_RETIMING = 4  # re-plans with gentler Cartesian ramps when joint accelerations exceed their limits


def _scaled(lim: CartesianConfig, scale: float) -> CartesianConfig:
    if scale == 1.0:
        return lim
    return lim.replace(
        max_acceleration_mps2=lim.max_acceleration_mps2 * scale,
        max_jerk_mps3=lim.max_jerk_mps3 * scale,
        max_angular_acceleration_radps2=lim.max_angular_acceleration_radps2 * scale,
        max_angular_jerk_radps3=lim.max_angular_jerk_radps3 * scale,
    )


def _segment_distance(p: np.ndarray, a: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance of points ``p`` (N, 3) from the segments ``a + s·d``, s ∈ [0, 1] (rows)."""
    dd = np.einsum("ij,ij->i", d, d)
    s = np.where(dd > 0, np.einsum("ij,ij->i", p - a, d) / np.where(dd > 0, dd, 1.0), 0.0)
    return np.linalg.norm(p - (a + np.clip(s, 0, 1)[:, None] * d), axis=1)


def _straight_joint_path(
    poses: list[Pose], path: WaypointPath, q_seed: np.ndarray, config: HardwareConfig, model, data
) -> JointTrajectory:
    """A straight tool move (container frame) at the path's speeds, as a joint trajectory."""
    cart = plan_cartesian(poses, config.cartesian, path.translational_speed_mps, path.rotational_speed_radps)
    s = cart.sample(config.dt_s)
    bMc = se3(config.cell.container.base_T_container)
    oMdes = [bMc * pin.SE3(R, p) for R, p in zip(s.rotation, s.position_m, strict=True)]
    Q = solve_path_ik(model, data, oMdes, q_seed, frame_id(model), config.ik, config.dt_s)
    return JointTrajectory(Q, config.dt_s)


def _joint_move(q_from: np.ndarray, q_to: np.ndarray, config: HardwareConfig, model, data) -> JointTrajectory:
    """A joint move at up to a quarter of the joint limits, slowed until the tool keeps under the
    safety guard's TCP speed cap (a long move at a quarter of the joint speeds would exceed it)."""
    fid, cap = frame_id(model), 0.95 * config.safety.max_tcp_speed_mps
    fraction = 0.25
    for _ in range(MAX_RETIMING + 1):
        move = plan_joint_move(q_from, q_to, config.joint_limits, config.dt_s, speed_fraction=fraction)
        if len(move) < 2:
            return move
        P = np.stack([forward_kinematics(model, data, q, fid).translation for q in move.q])
        speed = float(np.max(np.linalg.norm(np.gradient(P, config.dt_s, axis=0), axis=1)))
        if speed <= cap:
            break
        fraction *= 0.95 * cap / speed
    return move  # still too fast after the retries: the safety guard names the speed


def plan_approach(
    q_current: np.ndarray, start: Pose, path: WaypointPath, config: HardwareConfig, model, data
) -> JointTrajectory:
    """From ``q_current`` to the tool at ``start`` without crossing a container wall.

    Lift the tool straight up to ``approach_height_m`` above the wall tops (if it is lower), move in
    joint space to above the start (at up to a quarter of the joint limits and under the safety
    guard's TCP speed cap), then descend straight onto it. Starts at ``q_current`` exactly;
    a single sample if the tool is already at ``start``.
    """
    fid = frame_id(model)
    bMc = se3(config.cell.container.base_T_container)
    z_safe = config.cell.container.size[2] + config.approach_height_m
    cMt = bMc.actInv(forward_kinematics(model, data, q_current, fid))
    here = Pose.from_matrix(cMt.homogeneous)
    target = start.matrix()
    if np.allclose(cMt.homogeneous, target, atol=1e-6):  # already there (to well within IK accuracy)
        return JointTrajectory(q_current[None, :], config.dt_s)
    legs = []
    q = q_current
    if here.position[2] < z_safe:
        up = Pose((here.position[0], here.position[1], z_safe), here.rotvec)
        legs.append(_straight_joint_path([here, up], path, q, config, model, data))
        q = legs[-1].q[-1]
    above = Pose((start.position[0], start.position[1], max(z_safe, start.position[2])), start.rotvec)
    oMabove = bMc * pin.SE3(above.rotation, np.asarray(above.position))
    q_above = solve_ik(model, data, q, oMabove, fid, config.ik).q
    legs.append(_joint_move(q, q_above, config, model, data))
    if start.position[2] < above.position[2]:
        legs.append(_straight_joint_path([above, start], path, q_above, config, model, data))
    out = legs[0]
    for leg in legs[1:]:
        out = out.then(leg)
    check_limits(out, config.joint_limits)
    return out


def plan_park(
    q_current: np.ndarray, q_park: np.ndarray, path: WaypointPath, config: HardwareConfig, model, data
) -> JointTrajectory:
    """From ``q_current`` to the joint configuration ``q_park`` (e.g. a pose that keeps the tool out
    of a camera's view) without crossing a container wall: lift the tool straight up to
    ``approach_height_m`` above the wall tops if it is lower (at ``path``'s speeds), then one joint
    move (as in :func:`plan_approach`). A named joint configuration, unlike a tool pose, is reached
    the same way wherever the arm comes from. A single sample if the arm is already there.
    """
    fid = frame_id(model)
    q_current, q_park = np.asarray(q_current, dtype=float), np.asarray(q_park, dtype=float)
    if np.allclose(q_current, q_park, atol=1e-9):
        return JointTrajectory(q_current[None, :], config.dt_s)
    bMc = se3(config.cell.container.base_T_container)
    z_safe = config.cell.container.size[2] + config.approach_height_m
    here = Pose.from_matrix(bMc.actInv(forward_kinematics(model, data, q_current, fid)).homogeneous)
    out, q = None, q_current
    if here.position[2] < z_safe:
        up = Pose((here.position[0], here.position[1], z_safe), here.rotvec)
        out = _straight_joint_path([here, up], path, q, config, model, data)
        q = out.q[-1]
    move = _joint_move(q, q_park, config, model, data)
    out = move if out is None else out.then(move)
    check_limits(out, config.joint_limits)
    return out


def plan_skill(
    path: WaypointPath,
    config: HardwareConfig,
    q_current: np.ndarray | None = None,
    model: pin.Model | None = None,
    data: pin.Data | None = None,
) -> RobotPlan:
    """Plan ``path`` for the robot and cell of ``config``.

    With ``q_current`` (the robot's configuration) the plan starts there: ``plan.approach`` lifts
    the tool above the walls, moves over the start and descends onto it (:func:`plan_approach`),
    and the skill's IK continues from the approach's last configuration. Without it, the skill's
    IK is seeded at ``config.home_q_rad`` and ``plan.approach`` is None.

    Raises:
        IKError: a sample is unreachable, singular, or would need a branch flip.
        TrajectoryLimitError: the joint trajectory would exceed a joint speed or acceleration limit.
    """
    t_start = time.perf_counter()
    model = model if model is not None else load_model(config.cell.shovel.flange_T_tool)
    data = data if data is not None else model.createData()
    fid = frame_id(model)
    dt = config.dt_s

    bMc = se3(config.cell.container.base_T_container)
    approach = None
    if q_current is not None:
        approach = plan_approach(np.asarray(q_current, dtype=float), path.poses[0], path, config, model, data)
        q_seed = approach.q[-1]
    else:
        q_seed = np.asarray(config.home_q_rad, dtype=float)
    amax = np.asarray(config.joint_limits.acceleration_radps2)
    scale, t_smooth, t_ik = 1.0, 0.0, 0.0
    for attempt in range(MAX_RETIMING + 1):
        t0 = time.perf_counter()
        cart = plan_waypoint_path(path, _scaled(config.cartesian, scale))
        s = cart.sample(dt)
        t1 = time.perf_counter()
        Rb = np.einsum("ij,njk->nik", bMc.rotation, s.rotation)  # tool poses in the robot base frame
        pb = s.position_m @ bMc.rotation.T + bMc.translation
        oMdes = [pin.SE3(R, p) for R, p in zip(Rb, pb, strict=True)]
        P, Rm = np.empty((len(oMdes), 3)), np.empty((len(oMdes), 3, 3))  # FK at each solution, base frame
        Q = solve_path_ik(model, data, oMdes, q_seed, fid, config.ik, dt, achieved=(P, Rm))
        t_smooth, t_ik = t_smooth + t1 - t0, t_ik + time.perf_counter() - t1
        traj = JointTrajectory(Q, dt)
        problems = limit_violations(traj, config.joint_limits)
        if not problems or attempt == MAX_RETIMING or any(v.check != "joint_acceleration" for v in problems):
            break
        # Joint accelerations grow with the tool's (plus velocity terms that do not): slow the
        # ramps, not the cruise speed, so the timing stays comparable with the simulator's.
        scale *= 0.95 / float(np.max(np.abs(traj.qdd) / amax))
    check_limits(traj, config.joint_limits)

    if approach is not None and len(approach) == 1:
        approach = None  # already at the start
    # What the robot will do: FK of the joint samples, back in the container frame.
    cRb, cpb = bMc.rotation.T, -bMc.rotation.T @ bMc.translation
    P = P @ cRb.T + cpb
    Rm = np.einsum("ij,njk->nik", cRb, Rm)
    rot_dev = float(np.max(Rotation.from_matrix(np.einsum("nji,njk->nik", s.rotation, Rm)).magnitude()))
    seg = [cart.segments[i] for i in s.segment]
    A = np.stack([g.p0 for g in seg])
    D = np.stack([g.dp for g in seg])
    pos_dev = float(np.max(_segment_distance(P, A, D)))
    tcp_speed = np.linalg.norm(np.gradient(P, dt, axis=0), axis=1) if len(P) > 1 else np.zeros(1)
    lim = config.joint_limits
    report = PlanReport(
        skill=path.skill,
        duration_s=traj.duration_s,
        simulated_duration_s=path.simulated_duration_s,
        approach_duration_s=0.0 if approach is None else approach.duration_s,
        max_position_deviation_m=pos_dev,
        max_rotation_deviation_rad=rot_dev,
        max_joint_speed_ratio=float(np.max(np.abs(traj.qd) / np.asarray(lim.velocity_radps))),
        max_joint_acceleration_ratio=float(np.max(np.abs(traj.qdd) / np.asarray(lim.acceleration_radps2))),
        max_tcp_speed_mps=float(np.max(tcp_speed)),
        n_samples=len(traj),
        acceleration_scale=scale,
        planning_time_s=time.perf_counter() - t_start,
        smoothing_time_s=t_smooth,
        ik_time_s=t_ik,
    )
    return RobotPlan(path, cart, traj, approach, report)
