"""A simulated depth camera: renders the world's soil and shovel as a point cloud in the camera frame.

It implements :class:`hw.protocols.Camera` like the RealSense and Zivid drivers. A pinhole
camera at the cell's camera mount (``base_T_camera``, optical frame: z forward, x right, y down)
casts one ray per pixel onto the soil surface of the world process's particles (the surface is
`celebi.perception.SoilSurface`, the definition every simulated height map uses, on a fine
grid; each ray is intersected by fixed-point iteration, exact for a camera looking down at a
surface of moderate slope) and onto the shovel solid — the cell's shovel boxes at the world's
current tool pose — which hides what lies behind it, as it would from a real camera (the arm
itself is not rendered) and, with ``wall_thickness_m``, the container's walls and rim (the
calibration board on the tool is left out of depth, so a capture with it mounted measures the soil
as one without). Depth gets Gaussian noise
along the optical axis and a random fraction of pixels returns nothing, as on a real sensor; rays
that meet nothing are dropped. Faults: capture latency, every n-th capture timing out.

The camera renders from the cell's **true** frames (`sim_mocks.truth`: the nominal ones with the
configured errors) but reports the pose the cell file gives (`pose`), as a real camera reports
whatever it was told: a wrong cell file shows in the measurement, and calibration can find it.

`capture_image` renders a grey image in the depth frame (intrinsics: `intrinsics`; pixel centres
at OpenCV's integer coordinates): the board's printed face sampled from its image, the plate's
edges, the shovel and the walls in flat greys (the board plate in front of them), the soil darker,
with Gaussian noise — what hand-eye calibration detects the board in.
"""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from celebi.geometry import Box, Pose
from celebi.perception import HeightMapGrid, SoilSurface
from hw.charuco import board_image
from hw.config import HardwareConfig
from hw.protocols import (
    Camera,
    CameraIntrinsics,
    CameraPose,
    IntensityImage,
    PointCloud,
    check_if_already_connected,
    check_if_not_connected,
)
from sim_mocks.config import SimConfig
from sim_mocks.truth import true_frames
from sim_mocks.world import WorldClient

logger = logging.getLogger(__name__)
RAY_ITERATIONS = 12
PLATE_THICKNESS_M = 0.004  # the board's plate
BOARD_PX_PER_M = 8000.0  # the board image's resolution: finer than a pixel's footprint at 0.2 m
GREY = {"soil": 70.0, "shovel": 150.0, "wall": 190.0, "plate": 170.0}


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
        cell = config.hardware.cell
        self.truth = true_frames(config.sim.truth, cell)
        b = cell.board
        w, h = b.size_m
        # the plate in the board frame: the pattern plus its margin, printed face at z = 0
        self._plate = Box("board_plate", (w / 2, h / 2, PLATE_THICKNESS_M / 2),
                          (w / 2 + b.margin_m, h / 2 + b.margin_m, PLATE_THICKNESS_M / 2))
        self._board_image: np.ndarray | None = None  # made on the first image capture
        self._last_depths: tuple | None = None  # (key, (depth, inside)) of the last render (`_depths`)

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The pinhole of the rendering (OpenCV's convention: pixel centres at integer coordinates)."""
        s = self.config.sim.camera
        return CameraIntrinsics(s.fx_px, s.fy_px, s.width_px / 2 - 0.5, s.height_px / 2 - 0.5, s.width_px,
                                s.height_px)

    def _walls(self) -> tuple[Box, ...]:
        """The container's four walls (container frame) around its inner extent, if rendered."""
        t = self.config.sim.camera.wall_thickness_m
        if t <= 0:
            return ()
        L, W, H = self.config.hardware.cell.container.size
        return (
            Box("wall_back", (-t / 2, W / 2, H / 2), (t / 2, W / 2 + t, H / 2)),
            Box("wall_front", (L + t / 2, W / 2, H / 2), (t / 2, W / 2 + t, H / 2)),
            Box("wall_neg_y", (L / 2, -t / 2, H / 2), (L / 2, t / 2, H / 2)),
            Box("wall_pos_y", (L / 2, W + t / 2, H / 2), (L / 2, t / 2, H / 2)),
        )

    def _container_T_camera(self) -> np.ndarray:
        """The true camera in the true container frame (what the world really looks like from it)."""
        return np.linalg.inv(self.truth.base_T_container.matrix()) @ self.truth.base_T_camera.matrix()

    def _container_T_board(self, container_T_tool: np.ndarray) -> np.ndarray:
        return np.asarray(container_T_tool) @ self.truth.tool_T_board.matrix()

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def pose(self) -> CameraPose:
        return CameraPose(
            source=f"{self.config.hardware.cell.camera_pose_source()}, simulated",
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

    @check_if_not_connected
    def capture_image(self) -> IntensityImage:
        s = self.config.sim.camera
        self._captures += 1
        time.sleep(s.faults.latency_s)
        if self._world is None:
            self._world = WorldClient(self.config.sim.world, timeout_s=self.config.world_timeout_s)
        world = self._world.state()
        rng = np.random.default_rng(s.seed + self._captures)
        pixels = self.render_image(world.container_T_tool, rng)
        return IntensityImage(pixels, self.intrinsics, time.time(), "camera", self.pose)

    def render_image(self, container_T_tool: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The grey image (H, W) uint8 with the tool at ``container_T_tool`` (the soil as a flat grey:
        calibration needs the board, not the soil's shading)."""
        s, cell = self.config.sim.camera, self.config.hardware.cell
        cTcam = self._container_T_camera()
        o, d = cTcam[:3, 3], self._rays @ cTcam[:3, :3].T
        cTb = self._container_T_board(container_T_tool)
        hits = {
            "board": ray_box_depths(o, d, cTb, (self._plate,)),
            "shovel": ray_box_depths(o, d, np.asarray(container_T_tool), cell.shovel.boxes()),
            "wall": ray_box_depths(o, d, np.eye(4), self._walls()),
        }
        names = list(hits)
        t = np.stack([hits[n] for n in names])
        first = np.argmin(t, axis=0)
        nearest = np.min(t, axis=0)
        img = np.full(len(d), GREY["soil"])
        for k, name in enumerate(names):
            if name != "board":
                img[(first == k) & np.isfinite(nearest)] = GREY[name]
        on_board = (first == names.index("board")) & np.isfinite(nearest)
        img[on_board] = self._board_texture(o, d[on_board], nearest[on_board], cTb)
        img = img.reshape(s.height_px, s.width_px).astype(np.float32)
        img = cv2.GaussianBlur(img, (0, 0), 0.6)  # the optics' blur, about a pixel
        img += rng.normal(0.0, s.image_noise, img.shape).astype(np.float32)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)

    def _board_texture(self, o: np.ndarray, d: np.ndarray, t: np.ndarray, container_T_board: np.ndarray):
        """Grey levels where the rays hit the plate: the printed face from OpenCV's board image,
        the plate's edges and back plain."""
        b = self.config.hardware.cell.board
        if self._board_image is None:
            self._board_image = board_image(b, BOARD_PX_PER_M).astype(np.float32)
        bTc = np.linalg.inv(container_T_board)
        p = (o + t[:, None] * d) @ bTc[:3, :3].T + bTc[:3, 3]  # hit points, board frame
        face = np.abs(p[:, 2]) < 1e-6 * max(1.0, float(np.max(np.abs(t))))
        margin = b.margin_m * BOARD_PX_PER_M
        col = (p[:, 0] * BOARD_PX_PER_M + margin - 0.5).astype(np.float32)
        row = (p[:, 1] * BOARD_PX_PER_M + margin - 0.5).astype(np.float32)
        n, side = len(col), 1024  # remap's maps are images (under 32767 rows): lay the rays out in rows
        pad = (-n) % side
        maps = [np.pad(c, (0, pad)).reshape(-1, side) for c in (col, row)]
        texture = cv2.remap(self._board_image, maps[0], maps[1], cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=255.0).reshape(-1)[:n]
        return np.where(face, texture, GREY["plate"])

    def render(
        self,
        particles: np.ndarray,
        spacing_m: float,
        rng: np.random.Generator,
        container_T_tool: np.ndarray | None = None,
    ) -> np.ndarray:
        """Points (M, 3) in the camera frame where the pixels' rays first meet the soil surface or,
        with ``container_T_tool``, the shovel; each capture's own noise and missing pixels on top."""
        s = self.config.sim.camera
        depth, inside = self._depths(particles, spacing_m, container_T_tool)
        keep = inside & (rng.random(len(depth)) >= s.missing_fraction)
        depth = (
            depth[keep] + rng.normal(0.0, s.depth_noise_m, int(keep.sum()))
            if s.depth_noise_m
            else depth[keep]
        )
        return (self._rays[keep] * depth[:, None]).astype(np.float32)

    def _depths(self, particles: np.ndarray, spacing_m: float,
                container_T_tool: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Each pixel's noiseless depth and whether its ray meets anything, kept for the last scene
        seen: the preview renders a world at rest (the robot idle while a model computes: most of a
        loop) every second, and these are all of a render's time but its noise."""
        cTcam = self._container_T_camera()
        tool = None if container_T_tool is None else np.asarray(container_T_tool, dtype=float)
        digest = hashlib.blake2b(digest_size=16)
        for part in (particles, cTcam, tool if tool is not None else np.empty(0)):
            digest.update(np.ascontiguousarray(part).tobytes())
        key = (digest.digest(), np.shape(particles), float(spacing_m), tool is None)
        if self._last_depths is not None and self._last_depths[0] == key:
            return self._last_depths[1]
        s, hw = self.config.sim.camera, self.config.hardware
        size = hw.cell.container.size
        grid = HeightMapGrid.covering(size[:2], s.surface_cell_m)
        # the model's definition of the soil's surface (`SoilSurface.of_scene`: the world's lattice
        # spacing and particle volume, mirrored at the container's walls), on the camera's finer grid
        bounds = (0.0, float(size[0]), 0.0, float(size[1]))
        surface = SoilSurface(grid, spacing_m, particle_volume_m3=spacing_m**3, bounds_m=bounds)
        surface = surface.heights(particles)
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
        solids = [ray_box_depths(o, d, np.eye(4), self._walls())]
        if tool is not None:
            solids.append(ray_box_depths(o, d, tool, hw.cell.shovel.boxes()))
        for hit in solids:
            in_front = hit < np.where(inside, depth, np.inf)
            depth, inside = np.where(in_front, hit, depth), inside | in_front
        for array in (depth, inside):
            array.flags.writeable = False  # shared by the renders of the same scene
        self._last_depths = (key, (depth, inside))
        return depth, inside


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
