"""Faithful fakes of the vendor SDK modules, injected through ``sys.modules``.

Each reproduces the real module's names, signatures and failure behaviour that the drivers
rely on (checked against ur-rtde 1.6.5's and pyrealsense2 2.59's docstrings and zivid-python's
sources), plus a controller/device object that records calls and injects faults, as LeRobot's
SDK mocks do. The drivers run their real code paths against them.
"""
