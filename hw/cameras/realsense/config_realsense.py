"""Configuration of the Intel RealSense depth camera driver (pyrealsense2)."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from celebi.config_io import ConfigModel
from hw.protocols import CameraPose


class RealSenseCameraConfig(ConfigModel):
    """Depth stream of a RealSense camera, turned into a point cloud by librealsense.

    Examples:
        RealSenseCameraConfig()                                   # first device, 848×480 @ 30 fps
        RealSenseCameraConfig(serial_number="123456789", width=640, height=480, fps=15)
    """

    serial_number: str | None = None  # None: the first device found
    name: str = "realsense"
    width: Annotated[int, Field(ge=1, le=4096)] = 848
    height: Annotated[int, Field(ge=1, le=4096)] = 480
    fps: Annotated[int, Field(ge=1, le=300)] = 30
    warmup_frames: Annotated[int, Field(ge=0, le=1000)] = 15  # auto-exposure settles; these are dropped
    timeout_ms: Annotated[int, Field(ge=1, le=600_000)] = 2000
    frame_id: str = "realsense_depth"
    pose: CameraPose = CameraPose()
    # The left infrared imager (stream 1) beside depth: on a D4xx it is the depth frame's own viewpoint,
    # so its image and intrinsics are the point clouds' (what hand-eye calibration needs, `capture_image`)
    infrared: bool = True
    # frames dropped after the IR projector is switched off for an image (its dots fade out meanwhile)
    emitter_off_frames: Annotated[int, Field(ge=0, le=100)] = 3
