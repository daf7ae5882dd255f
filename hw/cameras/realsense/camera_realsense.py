"""Intel RealSense depth camera through pyrealsense2: depth stream → point cloud in metres.

librealsense does the deprojection (``rs.pointcloud().calculate(depth)``) with the device's own
intrinsics and depth scale, so the points are metric in the depth camera's frame. Pixels without
depth come back as (0, 0, 0) and are dropped.

`capture_image` (hand-eye calibration) reads the left infrared imager, which on a D4xx shares the
depth frame's viewpoint and intrinsics: the board is then found in the very frame the clouds are
in. The IR projector's dot pattern would swamp the board, so it is switched off for the image
(a few frames dropped while it fades) and on again after.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from hw.cameras.realsense.config_realsense import RealSenseCameraConfig
from hw.errors import ConnectionLostError, DeviceUnreachableError, FrameTimeoutError, HardwareError
from hw.protocols import (
    Camera,
    CameraIntrinsics,
    IntensityImage,
    PointCloud,
    check_if_already_connected,
    check_if_not_connected,
)
from hw.vendor import import_vendor

logger = logging.getLogger(__name__)


class RealSenseCamera(Camera):
    config_class = RealSenseCameraConfig

    def __init__(self, config: RealSenseCameraConfig):
        self.config = config
        self.name = config.name
        self._rs = None
        self._pipeline = None
        self._pointcloud = None
        self._profile = None

    def __str__(self) -> str:
        return f"RealSenseCamera({self.config.serial_number or 'first device'})"

    @property
    def is_connected(self) -> bool:
        return self._pipeline is not None

    @check_if_already_connected
    def connect(self) -> None:
        rs = import_vendor("pyrealsense2", driver="RealSense", package="pyrealsense2", extra="realsense")
        c = self.config
        pipeline, rs_config = rs.pipeline(), rs.config()
        if c.serial_number:
            rs_config.enable_device(c.serial_number)
        rs_config.enable_stream(rs.stream.depth, c.width, c.height, rs.format.z16, c.fps)
        if c.infrared:
            rs_config.enable_stream(rs.stream.infrared, 1, c.width, c.height, rs.format.y8, c.fps)
        try:
            profile = pipeline.start(rs_config)
        except RuntimeError as e:  # no device, wrong serial, unsupported stream mode
            raise DeviceUnreachableError(
                f"{self} cannot start a {c.width}x{c.height} z16 depth stream at {c.fps} fps: {e}"
            ) from e
        self._rs, self._pipeline, self._pointcloud, self._profile = rs, pipeline, rs.pointcloud(), profile
        scale = profile.get_device().first_depth_sensor().get_depth_scale()
        for _ in range(c.warmup_frames):
            self._wait()
        logger.info("%s connected (depth scale %.6f m/unit).", self, scale)

    def _wait(self):
        try:
            return self._pipeline.wait_for_frames(self.config.timeout_ms)
        except RuntimeError as e:  # librealsense: "Frame didn't arrive within N"
            if "arrive" in str(e):
                raise FrameTimeoutError(f"{self}: no frame within timeout_ms={self.config.timeout_ms}") from e
            raise ConnectionLostError(f"{self}: {e}") from e

    @check_if_not_connected
    def capture(self) -> PointCloud:
        frames = self._wait()
        host_time = time.time()
        depth = frames.get_depth_frame()
        if not depth:
            raise FrameTimeoutError(f"{self}: the frame set had no depth frame")
        points = self._pointcloud.calculate(depth)
        xyz = np.asanyarray(points.get_vertices()).view(np.float32).reshape(-1, 3)
        xyz = xyz[np.any(xyz != 0, axis=1)]
        return PointCloud(
            points_m=xyz.copy(),
            timestamp_s=host_time,
            frame_id=self.config.frame_id,
            pose=self.config.pose,
            device_timestamp_s=depth.get_timestamp() / 1000.0,  # librealsense reports milliseconds
        )

    @check_if_not_connected
    def capture_image(self) -> IntensityImage:
        if not self.config.infrared:
            raise HardwareError(f"{self}: infrared = false, so it gives no image (set [realsense] infrared)")
        rs = self._rs
        sensor = self._profile.get_device().first_depth_sensor()
        emitter = sensor.get_option(rs.option.emitter_enabled)
        sensor.set_option(rs.option.emitter_enabled, 0)
        try:
            for _ in range(self.config.emitter_off_frames):
                self._wait()
            frames = self._wait()
            host_time = time.time()
            ir = frames.get_infrared_frame(1)
            if not ir:
                raise FrameTimeoutError(f"{self}: the frame set had no infrared frame")
            pixels = np.asanyarray(ir.get_data()).astype(np.uint8, copy=True)
        finally:
            sensor.set_option(rs.option.emitter_enabled, emitter)
        k = self._profile.get_stream(rs.stream.infrared, 1).as_video_stream_profile().get_intrinsics()
        intrinsics = CameraIntrinsics(float(k.fx), float(k.fy), float(k.ppx), float(k.ppy), int(k.width),
                                      int(k.height), tuple(float(x) for x in k.coeffs))
        return IntensityImage(pixels, intrinsics, host_time, self.config.frame_id, self.config.pose)

    def close(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            except RuntimeError as e:  # already stopped or unplugged
                logger.warning("%s: pipeline.stop() failed: %s", self, e)
        self._pipeline = self._pointcloud = self._rs = self._profile = None
