"""Safety checks that every trajectory passes before a robot moves.

:class:`SafetyGuard` is the only path from a planned trajectory to ``Robot.execute``. It checks
what is about to be sent — the joint samples themselves, through FK — not the plan that produced
them, so a bug upstream cannot slip past it:

- sampled at the cell's control rate; duration at most ``max_duration_s``;
- joint positions inside the limits minus ``joint_margin_rad``; joint speeds and accelerations
  within the joint limits;
- the TCP inside the workspace box (robot base frame);
- TCP speed at most ``max_tcp_speed_mps``;
- the blade (its four corners and edge midpoints, simple geometry) inside the container with
  ``wall_clearance_m`` from every wall while any of it is below the wall tops, and never below
  the floor (+ ``floor_clearance_m``).

Every failed check is reported (not only the first), and a request that fails any of them
raises :class:`~hw.errors.SafetyViolation` before any driver call; a spy-driver test proves it.
"""

from __future__ import annotations

import logging
import threading

import numpy as np
import pinocchio as pin

from hw.config import CellConfig
from hw.errors import ProtectiveStopError, SafetyViolation
from hw.kinematics import frame_id, load_model
from hw.protocols import ExecutionResult, ProgressCallback, Robot
from hw.trajectory import JointTrajectory, limit_violations

logger = logging.getLogger(__name__)


def blade_points(width_m: float, length_m: float) -> np.ndarray:
    """Blade corners and edge midpoints in the tool frame (tip centre at the origin), (8, 3)."""
    h = width_m / 2
    return np.array([[0, y, z] for y in (-h, 0.0, h) for z in (0.0, length_m / 2, length_m)
                     if not (y == 0.0 and z == length_m / 2)], dtype=float)


class SafetyGuard:
    """Checks trajectories against the cell's safety limits and only then lets a robot run them."""

    def __init__(self, cell: CellConfig, model: pin.Model | None = None):
        self.cell = cell
        self.model = model if model is not None else load_model(cell.tool.flange_T_tool)
        self.data = self.model.createData()
        self._fid = frame_id(self.model)
        self._blade = blade_points(cell.tool.blade_width_m, cell.tool.blade_length_m)

    def _tool_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        P, R = np.empty((len(q), 3)), np.empty((len(q), 3, 3))
        for k in range(len(q)):
            pin.forwardKinematics(self.model, self.data, q[k])
            M = pin.updateFramePlacement(self.model, self.data, self._fid)
            P[k], R[k] = M.translation, M.rotation
        return P, R

    def violations(self, traj: JointTrajectory) -> list[str]:
        """Every safety check ``traj`` fails, as messages naming the quantity, value, limit and time."""
        s, out = self.cell.safety, []
        if abs(traj.dt_s - self.cell.dt_s) > 1e-12:
            out.append(f"trajectory dt_s {traj.dt_s} s is not the control period {self.cell.dt_s} s "
                       f"(control_rate_hz {self.cell.control_rate_hz})")
        if traj.duration_s > s.max_duration_s:
            out.append(f"duration {traj.duration_s:.3f} s exceeds max_duration_s {s.max_duration_s} s")
        out += limit_violations(traj, self.cell.joint_limits, margin_rad=s.joint_margin_rad)

        P, R = self._tool_poses(traj.q)  # tool in the base frame
        lo, hi = np.asarray(s.workspace_min_m), np.asarray(s.workspace_max_m)
        outside = np.flatnonzero(np.any((P < lo) | (P > hi), axis=1))
        if outside.size:
            k = outside[0]
            out.append(
                f"TCP at {np.round(P[k], 4).tolist()} m (t={k * traj.dt_s:.3f} s) leaves the workspace box "
                f"{list(lo)}..{list(hi)} m ({outside.size} samples outside)"
            )
        if len(P) > 1:
            speed = np.linalg.norm(np.gradient(P, traj.dt_s, axis=0), axis=1)
            k = int(np.argmax(speed))
            if speed[k] > s.max_tcp_speed_mps:
                out.append(f"TCP speed {speed[k]:.4f} m/s at t={k * traj.dt_s:.3f} s exceeds "
                           f"max_tcp_speed_mps {s.max_tcp_speed_mps} m/s")
        out += self._container_violations(P, R, traj.dt_s)
        return out

    def _container_violations(self, P: np.ndarray, R: np.ndarray, dt_s: float) -> list[str]:
        s, size = self.cell.safety, np.asarray(self.cell.container.size_m)
        bMc = self.cell.container.base_T_container.matrix()
        cRb, cpb = bMc[:3, :3].T, -bMc[:3, :3].T @ bMc[:3, 3]
        # Blade points in the container frame: (N, 8, 3).
        X = (P @ cRb.T + cpb)[:, None, :] + np.einsum("ij,njk,mk->nmi", cRb, R, self._blade)
        out = []
        below_top = X[..., 2] < size[2]
        c = s.wall_clearance_m
        inside = (X[..., 0] >= c) & (X[..., 0] <= size[0] - c) & (X[..., 1] >= c) & (X[..., 1] <= size[1] - c)
        bad = np.flatnonzero(np.any(below_top & ~inside, axis=1))
        if bad.size:
            k = bad[0]
            m = int(np.flatnonzero(below_top[k] & ~inside[k])[0])
            out.append(
                f"blade point {np.round(X[k, m], 4).tolist()} m (container frame, t={k * dt_s:.3f} s) is "
                f"below the wall tops ({size[2]} m) but closer than wall_clearance_m {c} m to a wall or "
                f"outside the container ({bad.size} samples)"
            )
        low = np.flatnonzero(np.any(X[..., 2] < s.floor_clearance_m - 1e-9, axis=1))
        if low.size:
            k = low[0]
            out.append(f"blade reaches z={X[k, :, 2].min():.4f} m at t={k * dt_s:.3f} s, below the container "
                       f"floor + floor_clearance_m {s.floor_clearance_m} m ({low.size} samples)")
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
        tol = self.cell.safety.start_tolerance_rad
        if np.max(gap) > tol:
            j = int(np.argmax(gap))
            raise SafetyViolation([
                f"robot is not at the trajectory's start: {traj.joint_names[j]} is {gap[j]:.4f} rad away "
                f"(start_tolerance_rad {tol}); plan from the current configuration (plan_skill q_current=...)"
            ])
        logger.info("%s: executing %d samples (%.3f s) after passing safety checks", robot, len(traj),
                    traj.duration_s)
        return robot.execute(traj, progress=progress, abort=abort)
