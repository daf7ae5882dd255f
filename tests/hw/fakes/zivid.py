"""Fake ``zivid`` (zivid-python 2.14): Application → Camera → capture_3d → Frame → PointCloud.

As the real SDK, the organised point cloud is (H, W, 3) float32 in millimetres with NaN where
there is no data, ``capture_3d`` rejects anything but a ``Settings`` instance, and the
Application must outlive the camera. ``capture_2d_3d`` needs settings with a ``color`` (2D) part
and gives the point cloud its ``rgba`` (the same pixels); ``zivid.experimental.calibration.
intrinsics(camera, settings)`` gives the OpenCV model of that pixel grid (`install_submodules`
puts the submodules where ``from zivid.experimental import calibration`` finds them).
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
    rgba: np.ndarray | None = None  # (H, W, 4) uint8: what the 2D acquisition sees, on the cloud's pixels
    fx: float = 420.0
    fy: float = 420.0


def make_module(dev: FakeZividDevice) -> types.ModuleType:
    zivid = types.ModuleType("zivid")

    class Settings:
        class Acquisition:
            def __init__(self, aperture: float | None = None, exposure_time=None):
                self.aperture = aperture

        def __init__(self, acquisitions=None, color=None, **kwargs):
            self.acquisitions = list(acquisitions or [])
            self.source = None
            self.color = color

        @classmethod
        def load(cls, file_name: str) -> Settings:
            s = cls(acquisitions=[cls.Acquisition()])
            s.source = str(file_name)
            return s

    class Settings2D:
        class Acquisition:
            def __init__(self, exposure_time=None, brightness: float | None = None):
                self.brightness = brightness

        def __init__(self, acquisitions=None):
            self.acquisitions = list(acquisitions or [])

    class _PointCloud:
        def __init__(self, color: bool = False):
            self._color = color

        def copy_data(self, data_format: str) -> np.ndarray:
            if data_format == "rgba" and self._color:
                return dev.rgba.copy()
            if data_format != "xyz":
                raise ValueError(f"unsupported data format {data_format!r} in this fake")
            return dev.xyz_mm.astype(np.float32).copy()

    class _FrameInfo:
        def __init__(self):
            self.time_stamp = datetime.datetime(2026, 12, 14, 6, 0, 0, tzinfo=datetime.timezone.utc)

    class Frame:
        def __init__(self, color: bool = False):
            self.info = _FrameInfo()
            self._color = color

        def point_cloud(self) -> _PointCloud:
            return _PointCloud(self._color)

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

        def capture_2d_3d(self, settings) -> Frame:
            if not isinstance(settings, Settings) or not isinstance(settings.color, Settings2D):
                raise RuntimeError("capture_2d_3d needs Settings with a color (Settings2D) part")
            if not self.connected or dev.fail_capture:
                raise RuntimeError("Camera is not connected")
            dev.captures += 1
            return Frame(color=True)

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

    def intrinsics(camera, settings=None):
        h, w = dev.xyz_mm.shape[:2]
        matrix = types.SimpleNamespace(fx=dev.fx, fy=dev.fy, cx=(w - 1) / 2, cy=(h - 1) / 2)
        distortion = types.SimpleNamespace(k1=0.0, k2=0.0, k3=0.0, p1=0.0, p2=0.0)
        return types.SimpleNamespace(camera_matrix=matrix, distortion=distortion)

    zivid.Application, zivid.Settings, zivid.Camera, zivid.Frame = Application, Settings, Camera, Frame
    zivid.Settings2D = Settings2D
    zivid.experimental = types.ModuleType("zivid.experimental")
    zivid.experimental.calibration = types.ModuleType("zivid.experimental.calibration")
    zivid.experimental.calibration.intrinsics = intrinsics
    return zivid


def install_submodules(monkeypatch, zivid: types.ModuleType) -> None:
    """``zivid``, ``zivid.experimental`` and ``zivid.experimental.calibration`` in sys.modules."""
    import sys

    monkeypatch.setitem(sys.modules, "zivid", zivid)
    monkeypatch.setitem(sys.modules, "zivid.experimental", zivid.experimental)
    monkeypatch.setitem(sys.modules, "zivid.experimental.calibration", zivid.experimental.calibration)
