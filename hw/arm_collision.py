"""The arm's own links against the cell's obstacles: Pinocchio's collision model, on coal.

`hw.safety` checks the shovel solid against the container exactly; this module checks the rest of
the arm — the base, the shoulder, the upper arm, the elbow, the forearm and the three wrist links,
each a capsule around the UR5e's real link (its DH frames carry no geometry: the shipped URDF is
kinematic only) — against what stands in the cell: the table the robot and the container stand on
(its top at the container's floor), the container's four walls (their thickness, up to the wall tops) and the
camera mount (a box around the camera pose). Every pair is a `pinocchio.CollisionPair` of a
`pinocchio.GeometryModel`; its distance per checked sample comes from `pinocchio.computeDistances`
(coal's exact capsule–box distance). A trajectory whose links come closer than
``safety.arm_clearance_m`` to an obstacle is refused, naming the link, the obstacle, the distance
and the time.

The capsules (radius, and the segment in the link's joint frame) follow the UR5e's published
dimensions: upper arm Ø ~110 mm offset 138 mm from the DH line along the shoulder axis, forearm
Ø ~85 mm, wrists Ø ~90 mm, base Ø 149 mm and 90 mm high under a shoulder Ø ~120 mm up to the
shoulder-lift axis (d1 = 162.5 mm). They are a few millimetres generous, never smaller than the link.
The base and the shoulder's vertical part stand on the table (their distance to it never changes:
that pair is not checked); against the walls and the camera mount they are.
Samples are checked every ``ARM_CHECK_STRIDE`` control periods (20 ms: at the guard's TCP speed
limit of 0.25 m/s a link moves at most ~1 cm between checks, and the clearance is kept on top).
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from celebi.geometry import Pose
from hw.violations import Violation

ARM_CHECK_STRIDE = 10
WALL_THICKNESS_M = 0.01
TABLE_HALF_SIZE_M = 1.5  # the table's extent around the base: wider than the UR5e's reach
TABLE_THICKNESS_M = 0.05


@dataclass(frozen=True)
class LinkCapsule:
    """A link's capsule: its joint, radius, and the segment's ends in the joint frame (m)."""

    name: str
    joint: str
    radius_m: float
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    on_table: bool = False  # stands on the table: its distance to it is fixed, not checked


UR5E_LINKS = (
    LinkCapsule("base", "universe", 0.076, (0.0, 0.0, 0.0), (0.0, 0.0, 0.09), on_table=True),
    LinkCapsule("shoulder", "shoulder_pan_joint", 0.062, (0.0, 0.0, 0.0), (0.0, 0.0, 0.1625), on_table=True),
    LinkCapsule("shoulder_lift", "shoulder_lift_joint", 0.062, (0.0, 0.0, -0.062), (0.0, 0.0, 0.138)),
    LinkCapsule("upper_arm", "shoulder_lift_joint", 0.058, (0.0, 0.0, 0.138), (-0.425, 0.0, 0.138)),
    LinkCapsule("elbow", "elbow_joint", 0.055, (0.0, 0.0, 0.0), (0.0, 0.0, 0.138)),
    LinkCapsule("forearm", "elbow_joint", 0.045, (0.0, 0.0, 0.007), (-0.3922, 0.0, 0.007)),
    LinkCapsule("wrist_1", "wrist_1_joint", 0.047, (0.0, 0.0, -0.01), (0.0, 0.0, 0.1333)),
    LinkCapsule("wrist_2", "wrist_2_joint", 0.047, (0.0, 0.0, -0.01), (0.0, 0.0, 0.0997)),
    LinkCapsule("wrist_3", "wrist_3_joint", 0.045, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0996)),
)


def _segment_placement(a: np.ndarray, b: np.ndarray) -> tuple[pin.SE3, float]:
    """The placement of a capsule (coal's axis: z, centred) from ``a`` to ``b``, and its length."""
    d = b - a
    length = float(np.linalg.norm(d))
    z = d / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return pin.SE3(np.column_stack([x, np.cross(z, x), z]), (a + b) / 2), length


def _box(name: str, lo: np.ndarray, hi: np.ndarray, frame: Pose) -> pin.GeometryObject:
    """An axis-aligned box [lo, hi] of ``frame`` (given in the robot base frame) as an obstacle."""
    placement = pin.SE3(frame.rotation, frame.apply(((lo + hi) / 2)[None])[0])
    return pin.GeometryObject(name, 0, placement, coal.Box(*(hi - lo)))


def cell_obstacles(cell, camera_mount_size_m=(0.12, 0.12, 0.12)) -> list[pin.GeometryObject]:
    """The table (top at the container floor), the four container walls and the camera mount, in the
    robot's base frame."""
    L, W, H = cell.container.size
    t = WALL_THICKNESS_M
    bMc = cell.container.base_T_container
    walls = {
        "back wall": ((-t, -t, 0.0), (0.0, W + t, H)),
        "front wall": ((L, -t, 0.0), (L + t, W + t, H)),
        "side wall y0": ((0.0, -t, 0.0), (L, 0.0, H)),
        "side wall y1": ((0.0, W, 0.0), (L, W + t, H)),
    }
    out = [_box(name, np.array(lo), np.array(hi), bMc) for name, (lo, hi) in walls.items()]
    floor_z = float(bMc.position[2])
    half = TABLE_HALF_SIZE_M
    out.append(_box("table", np.array([-half, -half, floor_z - TABLE_THICKNESS_M]),
                    np.array([half, half, floor_z]), Pose()))
    s = np.asarray(camera_mount_size_m, dtype=float) / 2
    out.append(_box("camera mount", -s, s, cell.camera.base_T_camera))
    return out


class ArmCollisionChecker:
    """The arm's link capsules and the cell's obstacles as one `pinocchio.GeometryModel`."""

    def __init__(self, model: pin.Model, cell, camera_mount_size_m=(0.12, 0.12, 0.12),
                 links: tuple[LinkCapsule, ...] = UR5E_LINKS):
        self.model, self.data = model, model.createData()
        self.geometry = pin.GeometryModel()
        self.links = links
        link_ids = []
        for link in links:
            placement, length = _segment_placement(np.array(link.start), np.array(link.end))
            obj = pin.GeometryObject(link.name, model.getJointId(link.joint), placement,
                                     coal.Capsule(link.radius_m, length))
            link_ids.append(self.geometry.addGeometryObject(obj))
        obstacles = cell_obstacles(cell, camera_mount_size_m)
        obstacle_ids = [self.geometry.addGeometryObject(o) for o in obstacles]
        self.pairs: list[tuple[str, str]] = []
        for i, link in zip(link_ids, links, strict=True):
            for j, obstacle in zip(obstacle_ids, obstacles, strict=True):
                if link.on_table and obstacle.name == "table":
                    continue
                self.geometry.addCollisionPair(pin.CollisionPair(i, j))
                self.pairs.append((link.name, obstacle.name))
        self.geometry_data = pin.GeometryData(self.geometry)

    def distances(self, q: np.ndarray) -> np.ndarray:
        """(N, pairs): each link's distance (m) to each obstacle at each configuration (negative:
        penetrating)."""
        out = np.empty((len(q), len(self.pairs)))
        for k, qk in enumerate(q):
            pin.computeDistances(self.model, self.data, self.geometry, self.geometry_data, qk)
            out[k] = [r.min_distance for r in self.geometry_data.distanceResults]
        return out

    def violations(self, q: np.ndarray, dt_s: float, clearance_m: float,
                   stride: int = ARM_CHECK_STRIDE) -> list[Violation]:
        """One violation per (link, obstacle) pair that comes closer than ``clearance_m``."""
        idx = np.unique(np.append(np.arange(0, len(q), stride), len(q) - 1))
        d = self.distances(q[idx])
        out = []
        for p, (link, obstacle) in enumerate(self.pairs):
            bad = np.flatnonzero(d[:, p] < clearance_m)
            if not bad.size:
                continue
            worst = int(bad[np.argmin(d[bad, p])])
            k = int(idx[worst])
            dist = float(d[worst, p])
            out.append(Violation(
                check="arm_clearance", value=dist, limit=clearance_m, unit="m", sample=k, time_s=k * dt_s,
                count=int(bad.size), part=link, wall=obstacle,
                message=f"the arm's {link} comes {dist * 1e3:+.1f} mm from the {obstacle} at "
                        f"t={k * dt_s:.3f} s: closer than arm_clearance_m {clearance_m} m "
                        f"({bad.size} checked samples)"))
        return out
