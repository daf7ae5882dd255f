"""Fake ``zivid`` (zivid-python 2.14): Application → Camera → capture_3d → Frame → PointCloud.

As the real SDK, the organised point cloud is (H, W, 3) float32 in millimetres with NaN where
there is no data, ``capture_3d`` rejects anything but a ``Settings`` instance, and the
Application must outlive the camera.
"""

from __future__ import annotations

import datetime
import types
from dataclasses import dataclass, field

import numpy as np


@dataclass
class FakeZividDevice:
    xyz_mm: np.ndarray  # (H, W, 3), NaN for missing points
    serial_number: str = "2020C0DE"
    present: bool = True
    fail_capture: bool = False
    released: list[str] = field(default_factory=list)
    captures: int = 0


def make_module(dev: FakeZividDevice) -> types.ModuleType:
    zivid = types.ModuleType("zivid")

    class Settings:
        class Acquisition:
            def __init__(self, aperture: float | None = None, exposure_time=None):
                self.aperture = aperture

        def __init__(self, acquisitions=None, **kwargs):
            self.acquisitions = list(acquisitions or [])
            self.source = None

        @classmethod
        def load(cls, file_name: str) -> Settings:
            s = cls(acquisitions=[cls.Acquisition()])
            s.source = str(file_name)
            return s

    class _PointCloud:
        def copy_data(self, data_format: str) -> np.ndarray:
            if data_format != "xyz":
                raise ValueError(f"unsupported data format {data_format!r} in this fake")
            return dev.xyz_mm.astype(np.float32).copy()

    class _FrameInfo:
        def __init__(self):
            self.time_stamp = datetime.datetime(2026, 12, 14, 6, 0, 0, tzinfo=datetime.timezone.utc)

    class Frame:
        def __init__(self):
            self.info = _FrameInfo()

        def point_cloud(self) -> _PointCloud:
            return _PointCloud()

    class Camera:
        def __init__(self):
            self.connected = True

        def capture_3d(self, settings) -> Frame:
            if not isinstance(settings, Settings):
                raise TypeError(
                    f"Unsupported type for argument settings. Got {type(settings)}, expected Settings."
                )
            if not self.connected:
                raise RuntimeError("Camera is not connected")
            if dev.fail_capture:
                raise RuntimeError("Camera disconnected during capture")
            dev.captures += 1
            return Frame()

        def disconnect(self) -> None:
            self.connected = False
            dev.released.append("camera.disconnect")

        def release(self) -> None:
            dev.released.append("camera.release")

    class Application:
        def __init__(self):
            self._released = False

        def connect_camera(self, serial_number: str | None = None) -> Camera:
            if not dev.present or serial_number not in (None, dev.serial_number):
                raise RuntimeError(f"No camera found with serial number: {serial_number}")
            return Camera()

        def release(self) -> None:
            dev.released.append("application.release")

    zivid.Application, zivid.Settings, zivid.Camera, zivid.Frame = Application, Settings, Camera, Frame
    return zivid
