from hw.cameras.realsense.camera_realsense import RealSenseCamera
from hw.cameras.realsense.config_realsense import RealSenseCameraConfig

__all__ = ["RealSenseCamera", "RealSenseCameraConfig"]
