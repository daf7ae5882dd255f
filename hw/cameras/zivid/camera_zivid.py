"""Zivid camera through zivid-python: one 3D capture → point cloud in metres.

zivid-python wraps the native Zivid SDK, which must be installed first (its wheel compiles
against it), so this driver lives in its own extra. The SDK returns an organised (H, W, 3)
point cloud in millimetres with NaN where there is no data; it is flattened, NaNs dropped and
converted to metres. The ``Application`` object is the SDK's driver and lives as long as the
connection.

`capture_image` (hand-eye calibration) takes a 2D+3D capture: its colour lies on the point
cloud's own pixels, so the grey image and the SDK's intrinsics of that pixel grid (OpenCV's model,
``zivid.experimental.calibration.intrinsics``) are the point clouds' frame.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from hw.cameras.zivid.config_zivid import ZividCameraConfig
from hw.errors import ConnectionLostError, DeviceUnreachableError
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

_SDK_NOTE = (
    "zivid's wheel compiles against Zivid's native SDK, which must be installed first "
    "(https://www.zivid.com/downloads), with a zivid-python version matching the SDK version"
)


class ZividCamera(Camera):
    config_class = ZividCameraConfig

    def __init__(self, config: ZividCameraConfig):
        self.config = config
        self.name = config.name
        self._zivid = None
        self._app = None
        self._camera = None
        self._settings = None

    def __str__(self) -> str:
        return f"ZividCamera({self.config.serial_number or 'first camera'})"

    @property
    def is_connected(self) -> bool:
        return self._camera is not None

    @check_if_already_connected
    def connect(self) -> None:
        zivid = import_vendor("zivid", driver="Zivid", package="zivid", extra="zivid", note=_SDK_NOTE)
        app = zivid.Application()
        try:
            if self.config.serial_number:
                camera = app.connect_camera(serial_number=self.config.serial_number)
            else:
                camera = app.connect_camera()
        except RuntimeError as e:  # no camera found, wrong serial, camera busy
            app.release()
            raise DeviceUnreachableError(f"{self} cannot connect: {e}") from e
        if self.config.settings_path is not None:
            settings = zivid.Settings.load(str(self.config.settings_path))
        else:
            settings = zivid.Settings(acquisitions=[zivid.Settings.Acquisition()])
        self._zivid, self._app, self._camera, self._settings = zivid, app, camera, settings
        logger.info("%s connected.", self)

    @check_if_not_connected
    def capture(self) -> PointCloud:
        try:
            frame = self._camera.capture_3d(self._settings)
            xyz_mm = frame.point_cloud().copy_data("xyz")  # (H, W, 3) float32, mm, NaN where missing
        except RuntimeError as e:
            raise ConnectionLostError(f"{self}: capture failed: {e}") from e
        host_time = time.time()
        xyz = xyz_mm.reshape(-1, 3)
        xyz = xyz[np.all(np.isfinite(xyz), axis=1)] / 1000.0
        stamp = getattr(getattr(frame, "info", None), "time_stamp", None)
        return PointCloud(
            points_m=xyz,
            timestamp_s=host_time,
            frame_id=self.config.frame_id,
            pose=self.config.pose,
            device_timestamp_s=stamp.timestamp() if stamp is not None else None,
        )

    @check_if_not_connected
    def capture_image(self) -> IntensityImage:
        zivid = self._zivid
        from zivid.experimental import calibration

        settings = self._settings
        if getattr(settings, "color", None) is None:  # one default 2D acquisition beside the 3D ones
            settings.color = zivid.Settings2D(acquisitions=[zivid.Settings2D.Acquisition()])
        try:
            frame = self._camera.capture_2d_3d(settings)
            rgba = frame.point_cloud().copy_data("rgba")  # (H, W, 4) uint8 on the cloud's pixels
            k = calibration.intrinsics(self._camera, settings)
        except RuntimeError as e:
            raise ConnectionLostError(f"{self}: 2D+3D capture failed: {e}") from e
        host_time = time.time()
        rgb = rgba[..., :3].astype(np.float32)
        grey = np.clip(np.round(rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32)), 0, 255)
        h, w = grey.shape
        m, d = k.camera_matrix, k.distortion
        intrinsics = CameraIntrinsics(float(m.fx), float(m.fy), float(m.cx), float(m.cy), w, h,
                                      (float(d.k1), float(d.k2), float(d.p1), float(d.p2), float(d.k3)))
        return IntensityImage(grey.astype(np.uint8), intrinsics, host_time, self.config.frame_id,
                              self.config.pose)

    def close(self) -> None:
        for obj, method in ((self._camera, "disconnect"), (self._camera, "release"), (self._app, "release")):
            if obj is None:
                continue
            try:
                getattr(obj, method)()
            except RuntimeError as e:
                logger.warning("%s: %s() failed: %s", self, method, e)
        self._camera = self._app = self._settings = self._zivid = None
