from hw.cameras.zivid.camera_zivid import ZividCamera
from hw.cameras.zivid.config_zivid import ZividCameraConfig

__all__ = ["ZividCamera", "ZividCameraConfig"]
