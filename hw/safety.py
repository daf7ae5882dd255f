"""Safety checks that every trajectory passes before a robot moves.

:class:`SafetyGuard` is the only path from a planned trajectory to ``Robot.execute``. It checks
what is about to be sent — the joint samples themselves, through FK — not the plan that produced
them, so a bug upstream cannot slip past it:

- sampled at the control rate; duration at most ``max_duration_s``;
- joint positions inside the limits minus ``joint_margin_rad``; joint speeds and accelerations
  within the joint limits;
- the TCP inside the workspace box (robot base frame);
- TCP speed at most ``max_tcp_speed_mps``;
- every link of the arm (`hw.arm_collision`: capsules on Pinocchio's collision model, coal) at
  least ``arm_clearance_m`` from the table, the container walls and the camera mount;
- the whole shovel solid — the blade with its thickness, both side plates and the back plate,
  the very boxes the simulator collides with (`celebi.cell.shovel_boxes`) — at least
  ``wall_clearance_m`` from every container wall wherever it is below the wall tops, and never
  below the floor (+ ``floor_clearance_m``). The test is exact for boxes: the part of a box
  below the wall tops is a polytope whose vertices are the box corners below the tops and the
  points where box edges cross the top plane; its distance to a wall is the smallest over those
  vertices, and its lowest point is a corner.

Every failed check is reported as a :class:`~hw.violations.Violation` (not only the first), and
a request that fails any of them raises :class:`~hw.errors.SafetyViolation` before any driver
call; a spy-driver test proves it.
"""

from __future__ import annotations

import logging
import threading

import numpy as np
import pinocchio as pin

from celebi.geometry import Box
from hw.arm_collision import ArmCollisionChecker
from hw.config import HardwareConfig
from hw.errors import ProtectiveStopError, SafetyViolation
from hw.kinematics import frame_id, load_model
from hw.protocols import ExecutionResult, ProgressCallback, Robot
from hw.trajectory import JointTrajectory, limit_violations
from hw.violations import Violation

logger = logging.getLogger(__name__)

#: the container walls: name → (axis, which side: 0 the wall at 0, 1 the wall at size[axis])
WALLS = {"back": (0, 0), "front": (0, 1), "side_y0": (1, 0), "side_y1": (1, 1)}


def below_top_vertices(corners: np.ndarray, top: float) -> tuple[np.ndarray, np.ndarray]:
    """The vertices of each box's part below ``top`` (z ≤ top) and which of them exist.

    ``corners`` (…, 8, 3) are box corners in the container frame (`Box.corners` order). Returns
    points (…, 20, 3): the 8 corners, then the 12 edge crossings of the plane z = top, and a mask
    (…, 20) of the ones that are vertices (corners below the top, edges that cross it).
    """
    e = Box.edges()
    a, b = corners[..., e[:, 0], :], corners[..., e[:, 1], :]
    za, zb = a[..., 2] - top, b[..., 2] - top
    crosses = za * zb < 0
    t = np.where(crosses, za / np.where(crosses, za - zb, 1.0), 0.0)
    crossing = a + t[..., None] * (b - a)
    points = np.concatenate([corners, crossing], axis=-2)
    mask = np.concatenate([corners[..., 2] <= top, crosses], axis=-1)
    return points, mask


class SafetyGuard:
    """Checks trajectories against the cell's safety limits and only then lets a robot run them."""

    def __init__(self, config: HardwareConfig, model: pin.Model | None = None):
        self.config = config
        self.model = model if model is not None else load_model(config.cell.shovel.flange_T_tool)
        self.data = self.model.createData()
        self._fid = frame_id(self.model)
        self._boxes = config.cell.shovel.boxes()
        self._corners = np.stack([b.corners() for b in self._boxes])  # (B, 8, 3), tool frame
        self.arm = ArmCollisionChecker(self.model, config.cell, config.safety.camera_mount_size_m)

    def _tool_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        P, R = np.empty((len(q), 3)), np.empty((len(q), 3, 3))
        for k in range(len(q)):
            pin.forwardKinematics(self.model, self.data, q[k])
            M = pin.updateFramePlacement(self.model, self.data, self._fid)
            P[k], R[k] = M.translation, M.rotation
        return P, R

    def violations(self, traj: JointTrajectory) -> list[Violation]:
        """Every safety check ``traj`` fails, each naming the quantity, value, limit and time."""
        cfg, s, out = self.config, self.config.safety, []
        if abs(traj.dt_s - cfg.dt_s) > 1e-12:
            out.append(Violation(
                check="sample_period", value=traj.dt_s, limit=cfg.dt_s, unit="s",
                message=f"trajectory dt_s {traj.dt_s} s is not the control period {cfg.dt_s} s "
                        f"(control_rate_hz {cfg.control_rate_hz})"))
        if traj.duration_s > s.max_duration_s:
            out.append(Violation(
                check="duration", value=traj.duration_s, limit=s.max_duration_s, unit="s",
                message=f"duration {traj.duration_s:.3f} s exceeds max_duration_s {s.max_duration_s} s"))
        out += limit_violations(traj, cfg.joint_limits, margin_rad=s.joint_margin_rad)

        P, R = self._tool_poses(traj.q)  # tool in the base frame
        lo, hi = np.asarray(s.workspace_min_m), np.asarray(s.workspace_max_m)
        outside = np.flatnonzero(np.any((P < lo) | (P > hi), axis=1))
        if outside.size:
            k = int(outside[0])
            gap = float(np.max(np.maximum(lo - P[k], P[k] - hi)))
            out.append(Violation(
                check="workspace", value=gap, limit=0.0, unit="m", sample=k, time_s=k * traj.dt_s,
                count=int(outside.size),
                message=f"TCP at {np.round(P[k], 4).tolist()} m (t={k * traj.dt_s:.3f} s) leaves the "
                        f"workspace box {list(lo)}..{list(hi)} m by {gap * 1e3:.1f} mm "
                        f"({outside.size} samples outside)"))
        if len(P) > 1:
            speed = np.linalg.norm(np.gradient(P, traj.dt_s, axis=0), axis=1)
            k = int(np.argmax(speed))
            if speed[k] > s.max_tcp_speed_mps:
                out.append(Violation(
                    check="tcp_speed", value=float(speed[k]), limit=s.max_tcp_speed_mps, unit="m/s", sample=k,
                    time_s=k * traj.dt_s, count=int(np.sum(speed > s.max_tcp_speed_mps)),
                    message=f"TCP speed {speed[k]:.4f} m/s at t={k * traj.dt_s:.3f} s exceeds "
                            f"max_tcp_speed_mps {s.max_tcp_speed_mps} m/s"))
        out += self._container_violations(P, R, traj.dt_s)
        out += self.arm.violations(traj.q, traj.dt_s, s.arm_clearance_m)
        return out

    def _shovel_corners(self, P: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Corners (N, B, 8, 3) of the shovel's boxes in the container frame, for base-frame tool poses."""
        cMb = self.config.cell.container.base_T_container.inverse()
        Pc, Rc = cMb.apply(P), np.einsum("ij,njk->nik", cMb.rotation, R)
        return Pc[:, None, None, :] + np.einsum("nij,bkj->nbki", Rc, self._corners)

    def _wall_distances(self, X: np.ndarray) -> np.ndarray:
        """(N, B, 4): distance (m) of each box's part below the wall tops to each of `WALLS`
        (negative: through the wall; inf: the box is wholly above the tops)."""
        size = np.asarray(self.config.cell.container.size)
        points, below = below_top_vertices(X, size[2])
        dist = [size[axis] - points[..., axis] if far else points[..., axis] for axis, far in WALLS.values()]
        return np.stack([np.min(np.where(below, d, np.inf), axis=-1) for d in dist], axis=-1)

    def wall_distances(self, traj: JointTrajectory) -> np.ndarray:
        """Per sample, shovel part (`celebi.cell.shovel_boxes` order) and wall (`WALLS` order):
        how far the part's portion below the wall tops is from the wall (m), shape (N, B, 4)."""
        return self._wall_distances(self._shovel_corners(*self._tool_poses(traj.q)))

    def _container_violations(self, P: np.ndarray, R: np.ndarray, dt_s: float) -> list[Violation]:
        """The shovel's boxes against the container walls (below their tops) and the floor."""
        s, size = self.config.safety, self.config.cell.container.size
        X = self._shovel_corners(P, R)
        distances = self._wall_distances(X)
        out = []
        for w, wall in enumerate(WALLS):
            for b, box in enumerate(self._boxes):
                closest = distances[:, b, w]
                bad = np.flatnonzero(closest < s.wall_clearance_m)
                if bad.size:
                    k = int(bad[np.argmin(closest[bad])])
                    d = float(closest[k])
                    out.append(Violation(
                        check="wall_clearance", value=d, limit=s.wall_clearance_m, unit="m", sample=k,
                        time_s=k * dt_s, count=int(bad.size), part=box.name, wall=wall,
                        message=f"shovel {box.name} is {d * 1e3:+.1f} mm from the {wall} wall below the wall "
                                f"tops ({size[2]} m) at t={k * dt_s:.3f} s: closer than wall_clearance_m "
                                f"{s.wall_clearance_m} m ({bad.size} samples)"))
        lowest = X[..., 2].min(axis=-1)  # (N, B): a box's lowest point is a corner
        for b, box in enumerate(self._boxes):
            bad = np.flatnonzero(lowest[:, b] < s.floor_clearance_m - 1e-9)
            if bad.size:
                k = int(bad[np.argmin(lowest[bad, b])])
                z = float(lowest[k, b])
                out.append(Violation(
                    check="floor_clearance", value=z, limit=s.floor_clearance_m, unit="m", sample=k,
                    time_s=k * dt_s, count=int(bad.size), part=box.name, wall="floor",
                    message=f"shovel {box.name} reaches z={z:.4f} m at t={k * dt_s:.3f} s, below the "
                            f"container floor + floor_clearance_m {s.floor_clearance_m} m "
                            f"({bad.size} samples)"))
        return out

    def check(self, traj: JointTrajectory) -> None:
        """Raise :class:`SafetyViolation` listing every failed check."""
        problems = self.violations(traj)
        if problems:
            raise SafetyViolation(problems)

    def execute(
        self,
        robot: Robot,
        traj: JointTrajectory,
        progress: ProgressCallback | None = None,
        abort: threading.Event | None = None,
    ) -> ExecutionResult:
        """Check ``traj``, then the robot's state, then execute. Nothing reaches the robot on failure.

        The static checks run first and make no driver call at all; only then is the robot asked
        for its status (protective stop) and position (it must be at the trajectory's start).
        """
        self.check(traj)
        status = robot.status()
        if status.protective_stop or status.emergency_stop:
            raise ProtectiveStopError(f"{robot} is in a protective or emergency stop ({status.detail}); "
                                      "an operator must clear it")
        q = robot.joint_positions()
        gap = np.abs(np.asarray(q) - traj.q[0])
        tol = self.config.safety.start_tolerance_rad
        if np.max(gap) > tol:
            j = int(np.argmax(gap))
            raise SafetyViolation([Violation(
                check="start_offset", value=float(gap[j]), limit=tol, unit="rad", sample=0, time_s=0.0,
                joint=traj.joint_names[j],
                message=f"robot is not at the trajectory's start: {traj.joint_names[j]} is {gap[j]:.4f} rad "
                        f"away (start_tolerance_rad {tol}); plan from the current configuration "
                        "(plan_skill q_current=...)")])
        logger.info("%s: executing %d samples (%.3f s) after passing safety checks", robot, len(traj),
                    traj.duration_s)
        return robot.execute(traj, progress=progress, abort=abort)
