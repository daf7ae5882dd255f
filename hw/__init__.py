"""Celebi's hardware layer: UR5e kinematics and IK, Ruckig smoothing, safety, robot and camera drivers.

Importing ``hw`` needs only the core dependencies (Pinocchio, Ruckig, numpy, scipy); the real
drivers import their vendor SDKs (ur-rtde, pyrealsense2, zivid) when they connect.
See docs/hardware.md.
"""
