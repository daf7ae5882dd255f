"""Fake ``pyrealsense2`` (2.59): a depth stream deprojected by a pinhole model, as librealsense does.

Invalid depth (0) deprojects to (0, 0, 0), like the real ``rs.pointcloud``; ``get_vertices()``
returns a structured float32 triple per pixel, which is what ``np.asanyarray(BufData)`` gives.
The left infrared imager (stream ``infrared``, index 1, y8) shares the depth stream's viewpoint and
intrinsics, as on a D4xx; with the IR projector on (``option.emitter_enabled``) its image carries
the projector's dot pattern, which the emitter's first frames off still show.
"""

from __future__ import annotations

import enum
import types
from dataclasses import dataclass, field

import numpy as np


@dataclass
class FakeRealSenseDevice:
    depth_mm: np.ndarray  # (H, W) uint16 depth image in depth units (scale below)
    depth_scale: float = 0.001
    fx: float = 420.0
    fy: float = 420.0
    serial_number: str = "123456789"
    present: bool = True
    frames_until_timeout: int | None = None  # stop delivering frames after this many
    frames_delivered: int = 0
    started_with: dict = field(default_factory=dict)
    stopped: bool = False
    infrared: np.ndarray | None = None  # (H, W) uint8: the scene as the left imager sees it
    emitter: float = 1.0
    frames_since_emitter_off: int = 0
    emitter_settle_frames: int = 2  # frames after switching the projector off that still show its dots
    infrared_started: bool = False

    def intrinsics(self) -> tuple[float, float, float, float]:
        h, w = self.depth_mm.shape
        return self.fx, self.fy, (w - 1) / 2, (h - 1) / 2


def make_module(dev: FakeRealSenseDevice) -> types.ModuleType:
    rs = types.ModuleType("pyrealsense2")

    class stream(enum.Enum):  # noqa: N801 (vendor API)
        depth = 1
        color = 2
        infrared = 3

    class format(enum.Enum):  # noqa: N801, A001
        z16 = 1
        bgr8 = 2
        y8 = 3

    class option(enum.Enum):  # noqa: N801
        emitter_enabled = 1

    class config:  # noqa: N801
        def __init__(self):
            self.streams, self.serial = [], None

        def enable_device(self, serial: str) -> None:
            self.serial = serial

        def enable_stream(self, stream_type, *args) -> None:
            index, (width, height, fmt, framerate) = (args[0], args[1:]) if len(args) == 5 else (0, args)
            self.streams.append((stream_type, index, width, height, fmt, framerate))

    class _sensor:
        def get_depth_scale(self) -> float:
            return dev.depth_scale

        def set_option(self, opt, value: float) -> None:
            if opt is option.emitter_enabled:
                if dev.emitter and not value:
                    dev.frames_since_emitter_off = 0
                dev.emitter = float(value)

        def get_option(self, opt) -> float:
            return dev.emitter

    class _device:
        def first_depth_sensor(self):
            return _sensor()

    class intrinsics:  # noqa: N801
        def __init__(self):
            h, w = dev.depth_mm.shape
            self.fx, self.fy, self.ppx, self.ppy = dev.intrinsics()
            self.width, self.height, self.coeffs = w, h, [0.0] * 5

    class _video_profile:
        def get_intrinsics(self):
            return intrinsics()

    class _stream_profile:
        def as_video_stream_profile(self):
            return _video_profile()

    class pipeline_profile:  # noqa: N801
        def get_device(self):
            return _device()

        def get_stream(self, stream_type, index: int = 0):
            return _stream_profile()

    class depth_frame:  # noqa: N801
        def __init__(self, image: np.ndarray, number: int):
            self.image, self.number = image, number

        def __bool__(self) -> bool:
            return True

        def get_timestamp(self) -> float:
            return 1000.0 + self.number * 1000.0 / 30  # ms

    class video_frame:  # noqa: N801
        def __init__(self, image: np.ndarray):
            self.image = image

        def __bool__(self) -> bool:
            return True

        def get_data(self):
            return self.image

    class composite_frame:  # noqa: N801
        def __init__(self, depth, infrared=None):
            self._depth, self._infrared = depth, infrared

        def get_depth_frame(self):
            return self._depth

        def get_infrared_frame(self, index: int = 0):
            return self._infrared

    class pipeline:  # noqa: N801
        def __init__(self):
            self._running, self._infrared = False, False

        def start(self, cfg: config | None = None) -> pipeline_profile:
            if not dev.present:
                raise RuntimeError("No device connected")
            if cfg is not None and cfg.serial not in (None, dev.serial_number):
                raise RuntimeError(f"Couldn't resolve requests: no device with serial {cfg.serial}")
            depth = [s for s in cfg.streams if s[0] is stream.depth]
            ir = [s for s in cfg.streams if s[0] is stream.infrared]
            ((_, _, w, h, fmt, fps),) = depth
            if (h, w) != dev.depth_mm.shape or fmt is not format.z16:
                raise RuntimeError("Couldn't resolve requests")
            if ir and (ir[0][1] != 1 or ir[0][2:4] != (w, h) or ir[0][4] is not format.y8):
                raise RuntimeError("Couldn't resolve requests")
            self._infrared = bool(ir)
            dev.started_with = {"width": w, "height": h, "fps": fps, "serial": cfg.serial}
            dev.infrared_started = bool(ir)
            self._running = True
            return pipeline_profile()

        def wait_for_frames(self, timeout_ms: int = 5000) -> composite_frame:
            if not self._running:
                raise RuntimeError("wait_for_frames cannot be called before start()")
            if dev.frames_until_timeout is not None and dev.frames_delivered >= dev.frames_until_timeout:
                raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
            dev.frames_delivered += 1
            infrared = None
            if self._infrared:
                image = dev.infrared if dev.infrared is not None else np.zeros(dev.depth_mm.shape, np.uint8)
                dots = dev.emitter or dev.frames_since_emitter_off < dev.emitter_settle_frames
                if dots:  # the projector's pattern over the scene: bright dots, a fifth of the pixels
                    image = image.copy()
                    rng = np.random.default_rng(dev.frames_delivered)
                    image[rng.random(image.shape) < 0.2] = 255
                dev.frames_since_emitter_off += 1
                infrared = video_frame(image)
            return composite_frame(depth_frame(dev.depth_mm.copy(), dev.frames_delivered), infrared)

        def stop(self) -> None:
            if not self._running:
                raise RuntimeError("stop() cannot be called before start()")
            self._running = False
            dev.stopped = True

    class points:  # noqa: N801
        def __init__(self, xyz: np.ndarray):
            self._xyz = xyz

        def get_vertices(self, dims: int = 1):
            out = np.zeros(len(self._xyz), dtype=[("f0", "<f4"), ("f1", "<f4"), ("f2", "<f4")])
            out["f0"], out["f1"], out["f2"] = self._xyz.T
            return out

    class pointcloud:  # noqa: N801
        def calculate(self, depth) -> points:
            fx, fy, cx, cy = dev.intrinsics()
            h, w = depth.image.shape
            v, u = np.mgrid[0:h, 0:w]
            z = depth.image.astype(np.float32) * dev.depth_scale
            xyz = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=-1).reshape(-1, 3)
            return points(xyz.astype(np.float32))

    for obj in (
        stream,
        format,
        config,
        pipeline,
        pipeline_profile,
        pointcloud,
        points,
        depth_frame,
        composite_frame,
        video_frame,
        option,
        intrinsics,
    ):
        setattr(rs, obj.__name__, obj)
    return rs
