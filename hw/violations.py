"""Limit violations as records: what failed, by how much, when and where.

Every check of the hardware layer (joint limits in :mod:`hw.trajectory`, the Cartesian caps in
:mod:`hw.cartesian`, the safety guard in :mod:`hw.safety`) reports a :class:`Violation` per
failed check, and callers decide on its fields (the planner retimes only when every violation
is a joint acceleration) — never on the words of a message. ``str(v)`` is the human-readable
message that names the quantity, the value, the limit and the time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Check = Literal[
    "sample_period",  # the trajectory is not sampled at the control rate
    "duration",  # longer than safety.max_duration_s
    "joint_position",  # outside the joint limits (minus the safety margin)
    "joint_speed",
    "joint_acceleration",
    "workspace",  # the TCP leaves the workspace box (base frame)
    "tcp_speed",
    "path_speed",  # a waypoint path's cruise speed above the Cartesian cap
    "wall_clearance",  # a part of the shovel too close to (or through) a container wall, below its top
    "floor_clearance",  # a part of the shovel below the container floor (+ clearance)
    "arm_clearance",  # a link of the arm too close to the table, a container wall or the camera mount
    "start_offset",  # the robot is not at the trajectory's first sample
]


@dataclass(frozen=True)
class Violation:
    """One failed check.

    ``value`` and ``limit`` are in ``unit`` (``limit`` is a (lo, hi) pair for a range); the first
    offending ``sample`` and its ``time_s``; ``count`` samples fail in all. ``joint`` names the
    joint of a joint check; ``part`` the part of the shovel (a `celebi.cell.shovel_boxes` name) or the
    arm's link, and ``wall`` the wall ("back", "front", "side_y0", "side_y1", "floor") or the obstacle
    (`hw.arm_collision.cell_obstacles`) of a clearance check.
    """

    check: Check
    value: float
    limit: float | tuple[float, float]
    unit: str
    message: str
    sample: int | None = None
    time_s: float | None = None
    count: int = 1
    joint: str | None = None
    part: str | None = None
    wall: str | None = None

    def __str__(self) -> str:
        return self.message
