"""Depth cameras: Intel RealSense (extra ``realsense``) and Zivid (extra ``zivid``).

Importing these packages does not import the vendor SDKs; ``connect()`` does.
"""
