"""Importing the hardware layer never imports a vendor SDK (they are optional extras)."""

from __future__ import annotations

import subprocess
import sys

VENDOR = ("rtde_control", "rtde_receive", "dashboard_client", "pyrealsense2", "zivid")


def test_hw_imports_no_vendor_sdk():
    code = (
        "import sys, hw, hw.planner, hw.safety, hw.ur5e, hw.cameras.realsense, hw.cameras.zivid\n"
        f"loaded = [m for m in {VENDOR!r} if m in sys.modules]\n"
        "assert not loaded, loaded\n"
        "assert not any(m.startswith(('celebi.sim', 'taichi')) for m in sys.modules), 'imports the sim'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
