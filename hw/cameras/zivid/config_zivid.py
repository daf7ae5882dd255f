"""Configuration of the Zivid camera driver (zivid-python, needs the native Zivid SDK)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from celebi.errors import ConfigError
from hw.protocols import CameraPose


@dataclass(frozen=True, kw_only=True)
class ZividCameraConfig:
    """A Zivid 2/2+ camera capturing 3D point clouds.

    Examples:
        ZividCameraConfig()                           # first camera, one default acquisition
        ZividCameraConfig(serial_number="2020C0DE", settings_path=Path("presets/consumer_goods.yml"))
    """

    serial_number: str | None = None  # None: the first camera found
    name: str = "zivid"
    settings_path: Path | None = None  # a settings .yml exported from Zivid Studio; None: SDK defaults
    frame_id: str = "zivid"
    pose: CameraPose = field(default_factory=CameraPose)

    def __post_init__(self) -> None:
        if self.settings_path is not None and not Path(self.settings_path).is_file():
            raise ConfigError(f"ZividCameraConfig.settings_path {self.settings_path} is not a file")
