"""UR5e through ur-rtde (extra ``ur``). Importing this package does not import ur-rtde."""

from hw.ur5e.config_ur5e import UR5eConfig
from hw.ur5e.ur5e import UR5e

__all__ = ["UR5e", "UR5eConfig"]
