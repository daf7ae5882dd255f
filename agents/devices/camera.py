"""The camera agent: a `hw.protocols.Camera` (RealSense, Zivid or simulated) behind Zenoh.

A capture request names the height-map grid (the task's); the reply carries the point cloud in
the camera frame, the container-frame height map on that grid (`celebi.perception`), the capture
time and the camera pose that was used, and the same cloud and map are published for recorders.
A low-rate, subsampled preview cloud is published while no capture runs.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh

from agents.devices.config import CameraAgentConfig
from agents.devices.serving import CDR, Agent, answer_queries, payload_of
from agents.transport import messages as m
from celebi.errors import CelebiError
from celebi.perception import HeightMapGrid, height_map_from_points
from celebi.perception.from_point_cloud import inside_container
from hw.config import HardwareConfig
from hw.protocols import Camera

logger = logging.getLogger(__name__)
#: a capture's height-map grid, bounded before any work (a 5 mm grid over a 1 m container is 200 × 200)
MAX_GRID_SIDE, MAX_GRID_CELLS = 4096, 1_000_000
CELL_SIZE_RANGE_M = (1e-4, 1.0)


class CameraAgent(Agent):
    kind = "camera"

    def __init__(self, config: CameraAgentConfig, camera: Camera, hardware: HardwareConfig, session):
        super().__init__(config, camera, hardware, session)
        self.camera = camera
        self._device = threading.Lock()  # one capture at a time; the preview yields to requests
        self._last_pose: np.ndarray | None = None

    def declare(self) -> None:
        s, k = self.session, self.keys
        self.pub = {
            n: self._declare(s.declare_publisher(k(f"camera/{n}"), encoding=CDR))
            for n in ("points", "height_map", "preview")
        }
        self._spawn(answer_queries, self._queryable("camera/capture", 8), self._capture)
        self._spawn(answer_queries, self._queryable("camera/image", 8), self._image)
        self._spawn(answer_queries, self._queryable("camera/reserve", 64), self._answer_reserve)
        self._declare_client_watch()
        self._spawn(answer_queries, self._queryable("camera/tf_static", 8), self._tf_static)
        if self.config.preview_rate_hz > 0:
            self._spawn(self._serve_preview, loop=True)

    def capture_msg(self, req):
        """Capture and measure on the request's grid (refused while another client holds the camera)."""
        held = self.ownership.held_by_other(req.client_key)  # the owner's own capture renews it
        if held:
            raise CelebiError(held)
        lo, hi = CELL_SIZE_RANGE_M
        side = MAX_GRID_SIDE
        if not (1 <= req.nx <= side and 1 <= req.ny <= side and req.nx * req.ny <= MAX_GRID_CELLS
                and np.isfinite(req.cell_size_m) and lo <= req.cell_size_m <= hi
                and np.isfinite(req.origin_x_m) and np.isfinite(req.origin_y_m)):
            raise CelebiError(
                f"capture grid must have nx, ny in [1, {side}], nx·ny <= {MAX_GRID_CELLS}, cell_size_m in "
                f"[{lo:g}, {hi:g}] and a finite origin; got {req.nx}×{req.ny}, {req.cell_size_m}, "
                f"({req.origin_x_m}, {req.origin_y_m})"
            )
        grid = HeightMapGrid((req.origin_x_m, req.origin_y_m), req.cell_size_m, (req.nx, req.ny))
        with self._device:
            cloud = self.camera.capture()
        c_T_cam = cloud.container_T_camera(self.hardware.cell)  # the cell's one camera transform
        cMcam = self._last_pose = c_T_cam.matrix()
        points = c_T_cam.apply(cloud.points_m.astype(float))
        soil = inside_container(points, self.hardware.cell.container.size, self.config.wall_margin_m)
        hm = height_map_from_points(soil, grid)
        t = cloud.timestamp_s
        bMcam = self.hardware.cell.container.base_T_container.matrix() @ cMcam
        pose = m.make(m.T.POSE_STAMPED, header=m.header("base", t), pose=m.pose_msg(bMcam))
        return m.make(
            m.T.CAPTURE,
            header=m.header(cloud.frame_id, t),
            request_id=req.request_id,
            cloud=m.point_cloud(cloud.points_m, cloud.frame_id, t),
            height_map=m.height_image(hm.heights, t),
            origin_x_m=grid.origin[0],
            origin_y_m=grid.origin[1],
            cell_size_m=grid.cell_size,
            filled_fraction=hm.filled_fraction,
            camera_pose=pose,
            pose_source=cloud.pose.source,
        )

    def _capture(self, query: zenoh.Query) -> bytes:
        cap = self.capture_msg(m.deserialize(payload_of(query), m.T.CAPTURE_REQUEST))
        self.pub["points"].put(m.serialize(cap.cloud))
        self.pub["height_map"].put(m.serialize(cap.height_map))
        return m.serialize(cap)

    def image_msg(self, req):
        """A grey image for calibration, with its intrinsics and the camera pose in use (refused while
        another client holds the camera)."""
        held = self.ownership.held_by_other(req.client_key)
        if held:
            raise CelebiError(held)
        with self._device:
            image = self.camera.capture_image()
        t = image.timestamp_s
        pose = image.pose
        cell = self.hardware.cell
        if pose.parent_T_camera is None:  # uncalibrated: a zero pose, and the source says so
            pose_msg = m.make(m.T.POSE)
        else:
            c_T_cam = cell.container_T_camera(pose.parent_T_camera, pose.parent_frame)
            pose_msg = m.pose_msg((cell.container.base_T_container @ c_T_cam).matrix())
        stamped = m.make(m.T.POSE_STAMPED, header=m.header("base", t), pose=pose_msg)
        return m.make(
            m.T.CALIBRATION_IMAGE,
            header=m.header(image.frame_id, t),
            request_id=req.request_id,
            image=m.mono_image(image.pixels, image.frame_id, t),
            info=m.camera_info(image.intrinsics, image.frame_id, t),
            camera_pose=stamped,
            pose_source=pose.source,
        )

    def _image(self, query: zenoh.Query) -> bytes:
        return m.serialize(self.image_msg(m.deserialize(payload_of(query), m.T.CAPTURE_REQUEST)))

    def _tf_static(self, _query: zenoh.Query) -> bytes:
        if self._last_pose is None:
            raise CelebiError("no capture yet: the camera pose is known after the first capture")
        return m.serialize(m.tf_message([m.transform_stamped("container", "camera", self._last_pose)]))

    def _serve_preview(self) -> None:
        period = 1.0 / self.config.preview_rate_hz
        rng = np.random.default_rng(0)
        while not self._closing.wait(period):
            if not self._device.acquire(blocking=False):
                continue  # a capture is running
            try:
                cloud = self.camera.capture()
            except (TimeoutError, ConnectionError, CelebiError) as e:
                logger.debug("preview skipped: %s", e)
                continue
            finally:
                self._device.release()
            pts = cloud.points_m
            if len(pts) > self.config.preview_points:
                pts = pts[rng.choice(len(pts), self.config.preview_points, replace=False)]
            self.pub["preview"].put(m.serialize(m.point_cloud(pts, cloud.frame_id, time.time())))
