"""Configuration of the Intel RealSense depth camera driver (pyrealsense2)."""

from __future__ import annotations

from dataclasses import dataclass, field

from celebi.errors import ConfigError
from hw.protocols import CameraPose


@dataclass(frozen=True, kw_only=True)
class RealSenseCameraConfig:
    """Depth stream of a RealSense camera, turned into a point cloud by librealsense.

    Examples:
        RealSenseCameraConfig()                                   # first device, 848×480 @ 30 fps
        RealSenseCameraConfig(serial_number="123456789", width=640, height=480, fps=15)
    """

    serial_number: str | None = None  # None: the first device found
    name: str = "realsense"
    width: int = 848
    height: int = 480
    fps: int = 30
    warmup_frames: int = 15  # auto-exposure settles over the first frames; they are dropped
    timeout_ms: int = 2000
    frame_id: str = "realsense_depth"
    pose: CameraPose = field(default_factory=CameraPose)

    def __post_init__(self) -> None:
        for name, lo, hi in (("width", 1, 4096), ("height", 1, 4096), ("fps", 1, 300),
                             ("warmup_frames", 0, 1000), ("timeout_ms", 1, 600_000)):
            v = getattr(self, name)
            if not (isinstance(v, int) and lo <= v <= hi):
                raise ConfigError(f"RealSenseCameraConfig.{name} must be an int in [{lo}, {hi}], got {v!r}")
