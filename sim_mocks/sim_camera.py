"""A simulated depth camera: renders the world's soil and shovel as a point cloud in the camera frame.

It implements :class:`hw.protocols.Camera` like the RealSense and Zivid drivers. A pinhole
camera at the cell's camera mount (``base_T_camera``, optical frame: z forward, x right, y down)
casts one ray per pixel onto the soil surface of the world process's particles (the surface is
`celebi.perception.SoilSurface`, the definition every simulated height map uses, on a fine
grid; each ray is intersected by fixed-point iteration, exact for a camera looking down at a
surface of moderate slope) and onto the shovel solid — the cell's shovel boxes at the world's
current tool pose — which hides what lies behind it, as it would from a real camera (the arm
itself is not rendered). Depth gets Gaussian noise along the optical axis and a random fraction
of pixels returns nothing, as on a real sensor; rays that meet neither soil nor shovel are
dropped. Faults: capture latency, every n-th capture timing out.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from celebi.geometry import Pose
from celebi.perception import HeightMapGrid, SoilSurface
from hw.config import HardwareConfig
from hw.protocols import Camera, CameraPose, PointCloud, check_if_already_connected, check_if_not_connected
from sim_mocks.config import SimConfig
from sim_mocks.world import WorldClient

logger = logging.getLogger(__name__)
RAY_ITERATIONS = 12


@dataclass(frozen=True)
class SimDepthCameraConfig:
    """``base_T_camera``: the camera's optical frame in the robot base (default: the cell's nominal mount)."""

    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    base_T_camera: Pose | None = None

    def __post_init__(self) -> None:
        if self.base_T_camera is None:
            object.__setattr__(self, "base_T_camera", self.hardware.cell.camera.base_T_camera)

    world_timeout_s: float = 5.0  # how long a capture waits for the world to answer a connection


class SimDepthCamera(Camera):
    config_class = SimDepthCameraConfig
    name = "sim_depth_camera"

    def __init__(self, config: SimDepthCameraConfig):
        self.config = config
        self._connected = False
        self._world: WorldClient | None = None
        self._captures = 0
        s = config.sim.camera
        u, v = np.meshgrid(np.arange(s.width_px) + 0.5, np.arange(s.height_px) + 0.5)
        self._rays = np.stack(
            [(u - s.width_px / 2) / s.fx_px, (v - s.height_px / 2) / s.fy_px, np.ones_like(u)], axis=-1
        ).reshape(-1, 3)  # camera frame, z = 1

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def pose(self) -> CameraPose:
        return CameraPose(
            source="configured (simulated camera mount)",
            parent_frame="base",
            parent_T_camera=self.config.base_T_camera,
        )

    @check_if_already_connected
    def connect(self) -> None:
        self._connected = True  # the world is reached at capture time: it may start later

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None
        self._connected = False

    @check_if_not_connected
    def capture(self) -> PointCloud:
        s = self.config.sim.camera
        self._captures += 1
        time.sleep(s.faults.latency_s)
        if s.faults.drop_every_n and self._captures % s.faults.drop_every_n == 0:
            raise TimeoutError(f"{self}: no frame arrived (injected drop of capture {self._captures})")
        if self._world is None:
            self._world = WorldClient(self.config.sim.world, timeout_s=self.config.world_timeout_s)
        world = self._world.state()
        t = time.time()
        rng = np.random.default_rng(s.seed + self._captures)
        points = self.render(world.particles, world.spacing_m, rng, world.container_T_tool)
        return PointCloud(points_m=points, timestamp_s=t, frame_id="camera", pose=self.pose)

    def render(
        self,
        particles: np.ndarray,
        spacing_m: float,
        rng: np.random.Generator,
        container_T_tool: np.ndarray | None = None,
    ) -> np.ndarray:
        """Points (M, 3) in the camera frame where the pixels' rays first meet the soil surface or,
        with ``container_T_tool``, the shovel."""
        s, hw = self.config.sim.camera, self.config.hardware
        size = hw.cell.container.size
        grid = HeightMapGrid.covering(size[:2], s.surface_cell_m)
        surface = SoilSurface(grid, spacing_m).heights(particles)
        cTcam = (
            np.linalg.inv(hw.cell.container.base_T_container.matrix()) @ self.config.base_T_camera.matrix()
        )
        o, d = cTcam[:3, 3], self._rays @ cTcam[:3, :3].T
        if np.any(d[:, 2] >= 0):
            raise ValueError(
                f"{self}: every pixel ray must point down into the container; check base_T_camera"
            )
        z = np.full(len(d), float(surface.mean()))
        for _ in range(RAY_ITERATIONS):
            depth = (z - o[2]) / d[:, 2]  # camera-frame depth: the rays have unit z in the camera frame
            p = o + depth[:, None] * d
            ix, iy, inside = grid.cell_index(p[:, :2])
            z = np.where(
                inside, surface[np.clip(ix, 0, grid.shape[0] - 1), np.clip(iy, 0, grid.shape[1] - 1)], z
            )
        if container_T_tool is not None:
            shovel = ray_box_depths(o, d, np.asarray(container_T_tool), hw.cell.shovel.boxes())
            in_front = shovel < np.where(inside, depth, np.inf)
            depth, inside = np.where(in_front, shovel, depth), inside | in_front
        keep = inside & (rng.random(len(d)) >= s.missing_fraction)
        depth = (
            depth[keep] + rng.normal(0.0, s.depth_noise_m, int(keep.sum()))
            if s.depth_noise_m
            else depth[keep]
        )
        return (self._rays[keep] * depth[:, None]).astype(np.float32)


def ray_box_depths(origin: np.ndarray, directions: np.ndarray, frame_T_tool: np.ndarray, boxes) -> np.ndarray:
    """Ray parameter (R,) of the first hit of the rays ``origin + t·directions`` (frame coordinates)
    with any of the tool-frame ``boxes`` placed at ``frame_T_tool``; inf where a ray misses them all.

    Slab test per box in its own (tool) frame: the ray is inside a box for t in
    [max of the entry parameters, min of the exit parameters] over the three axes.
    """
    R, p = frame_T_tool[:3, :3], frame_T_tool[:3, 3]
    o = R.T @ (np.asarray(origin, dtype=float) - p)
    d = np.asarray(directions, dtype=float) @ R  # rows: Rᵀ d
    d = np.where(np.abs(d) < 1e-12, 1e-12, d)
    best = np.full(len(d), np.inf)
    for box in boxes:
        c, h = np.asarray(box.centre), np.asarray(box.half)
        t1, t2 = (c - h - o) / d, (c + h - o) / d
        t_in = np.max(np.minimum(t1, t2), axis=1)
        t_out = np.min(np.maximum(t1, t2), axis=1)
        hit = (t_out >= np.maximum(t_in, 0.0))
        best = np.where(hit & (t_in < best), np.maximum(t_in, 0.0), best)
    return best
