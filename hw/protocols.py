"""The device interfaces every robot and camera implements: real drivers here, simulated ones in
``sim_mocks``.

They follow LeRobot's device pattern: a lifecycle (``connect`` / ``close``, context manager,
``is_connected``), precondition decorators instead of copy-pasted checks, and named errors from
:mod:`hw.errors`. A robot executes a whole :class:`~hw.trajectory.JointTrajectory` (it owns the
real-time loop); a camera returns a :class:`PointCloud` stamped with its capture time and with
where its pose comes from.
"""

from __future__ import annotations

import abc
import functools
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Literal, TypeVar

import numpy as np

from celebi.cell import Cell
from celebi.config_io import ConfigModel
from celebi.errors import ConfigError
from celebi.geometry import Pose
from hw.errors import DeviceAlreadyConnectedError, DeviceNotConnectedError, HardwareError
from hw.trajectory import JointTrajectory

F = TypeVar("F", bound=Callable[..., Any])


def check_if_not_connected(method: F) -> F:
    """Raise :class:`DeviceNotConnectedError` unless the device is connected."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected; call connect() first")
        return method(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]


def check_if_already_connected(method: F) -> F:
    """Raise :class:`DeviceAlreadyConnectedError` if the device is connected."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if self.is_connected:
            raise DeviceAlreadyConnectedError(f"{self} is already connected")
        return method(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]


class _Device(abc.ABC):
    name: str = "device"

    def __str__(self) -> str:
        return f"{type(self).__name__}({self.name})"

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool:
        """Whether the link to the device is up (works while disconnected)."""

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the link to the device.

        Raises:
            DeviceAlreadyConnectedError: already connected.
            MissingDriverError: the vendor package is not installed.
            ConnectionError: the device cannot be reached (the message names it).
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Release the device; safe to call twice and after a lost connection."""

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------------------- robot


@dataclass(frozen=True)
class RobotStatus:
    """A snapshot of the robot; ``protective_stop`` / ``emergency_stop`` block all motion."""

    connected: bool
    q_rad: np.ndarray | None  # None when disconnected
    protective_stop: bool = False
    emergency_stop: bool = False
    executing: bool = False
    ready: bool = False  # powered, brakes released, control program running
    detail: str = ""  # vendor-specific modes, for logs


@dataclass(frozen=True)
class ExecutionProgress:
    """Passed to the progress callback while a trajectory runs."""

    sample_index: int  # last sample sent
    n_samples: int
    elapsed_s: float

    @property
    def fraction(self) -> float:
        return (self.sample_index + 1) / self.n_samples


class ExecutionStatus(str, Enum):
    COMPLETED = "completed"
    ABORTED = "aborted"  # the abort event or stop() ended it early; the robot was decelerated

    @classmethod
    def _missing_(cls, value):
        raise ConfigError(f"{value!r} is not an execution status; allowed: {[m.value for m in cls]}")


@dataclass(frozen=True)
class ExecutionResult:
    status: ExecutionStatus
    samples_sent: int
    n_samples: int
    duration_s: float
    final_q_rad: np.ndarray = field(repr=False)
    late_cycles: int = 0  # control cycles whose work overran the period (a sample sent late)


ProgressCallback = Callable[[ExecutionProgress], None]


class Robot(_Device):
    """A 6-axis arm that executes joint trajectories (real: :class:`hw.ur5e.UR5e`).

    Faults that end a motion (protective or emergency stop, a dropped link) are raised as
    :class:`~hw.errors.ProtectiveStopError` / :class:`~hw.errors.ConnectionLostError`, after the
    driver has stopped sending; an abort the caller asked for is a normal result.
    """

    @abc.abstractmethod
    def joint_positions(self) -> np.ndarray:
        """Measured joint positions (rad, shoulder pan first)."""

    @abc.abstractmethod
    def joint_velocities(self) -> np.ndarray:
        """Measured joint velocities (rad/s, shoulder pan first); zeros at rest."""

    @abc.abstractmethod
    def execute(
        self,
        trajectory: JointTrajectory,
        progress: ProgressCallback | None = None,
        abort: threading.Event | None = None,
    ) -> ExecutionResult:
        """Run ``trajectory`` to its end (blocking), or until ``abort`` is set or :meth:`stop` is called.

        The robot must already be at ``trajectory.q[0]`` (within the driver's tolerance);
        callers go through :class:`hw.safety.SafetyGuard`, which checks that and every safety
        limit before this is called.

        Raises:
            DeviceNotConnectedError: not connected.
            TrajectoryError: the trajectory does not start at the current configuration, or its
                ``dt_s`` is not the driver's control period.
            ProtectiveStopError: the robot is (or went) into a protective or emergency stop.
            ConnectionLostError: the link dropped during the motion.
        """

    @abc.abstractmethod
    def stop(self) -> None:
        """Decelerate to rest now; callable from any thread, also while :meth:`execute` runs."""

    @abc.abstractmethod
    def status(self) -> RobotStatus:
        """Current status; works while disconnected (``connected=False``)."""


# -------------------------------------------------------------------------------------- camera


class CameraPose(ConfigModel):
    """Where a camera's extrinsics come from: ``parent_T_camera`` and its provenance.

    ``source`` says how much to trust it: "hand-eye calibration <file>", "configured" (e.g. the
    cell's nominal mount, `celebi.cell.CameraMount`), or "uncalibrated" (then ``parent_T_camera``
    is None and points stay in the camera frame). ``parent_frame``: "base" or "container".
    """

    source: str = "uncalibrated"
    parent_frame: Literal["base", "container"] = "base"
    parent_T_camera: Pose | None = None


@dataclass(frozen=True)
class PointCloud:
    """Points (N, 3) in metres in the camera frame ``frame_id``, valid points only."""

    points_m: np.ndarray
    timestamp_s: float  # capture time, host clock (time.time())
    frame_id: str
    pose: CameraPose = field(default_factory=CameraPose)
    device_timestamp_s: float | None = None  # the camera's own clock, when it has one
    colors: np.ndarray | None = None  # (N, 3) uint8 RGB, when captured

    def __post_init__(self) -> None:
        pts = np.asarray(self.points_m, dtype=np.float32)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ConfigError(f"PointCloud.points_m must have shape (N, 3), got {pts.shape}")
        object.__setattr__(self, "points_m", pts)

    def __len__(self) -> int:
        return len(self.points_m)

    def container_T_camera(self, cell: Cell) -> Pose:
        """The pose of the camera that took this cloud in ``cell``'s container frame
        (`celebi.cell.Cell.container_T_camera` of its pose); an uncalibrated camera is an error."""
        if self.pose.parent_T_camera is None:
            raise ConfigError(f"camera {self.frame_id!r} has no pose ({self.pose.source}); calibrate it")
        return cell.container_T_camera(self.pose.parent_T_camera, self.pose.parent_frame)

    def in_container_frame(self, cell: Cell) -> np.ndarray:
        """The points in ``cell``'s container frame."""
        return self.container_T_camera(cell).apply(self.points_m)


@dataclass(frozen=True)
class CameraIntrinsics:
    """A pinhole camera with OpenCV's distortion model: focal lengths and principal point (px),
    ``distortion`` (k1, k2, p1, p2, k3) and the image size (px)."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int
    height_px: int
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def matrix(self) -> np.ndarray:
        """OpenCV's 3×3 camera matrix K."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class IntensityImage:
    """A grey image (H, W) uint8 taken in the frame of the camera's point clouds (``frame_id``), with
    the intrinsics that project that frame onto it: what hand-eye calibration detects a board in."""

    pixels: np.ndarray
    intrinsics: CameraIntrinsics
    timestamp_s: float
    frame_id: str
    pose: CameraPose = field(default_factory=CameraPose)

    def __post_init__(self) -> None:
        px = np.asarray(self.pixels)
        k = self.intrinsics
        if px.dtype != np.uint8 or px.shape != (k.height_px, k.width_px):
            raise ConfigError(f"IntensityImage.pixels must be uint8 of shape ({k.height_px}, {k.width_px}) "
                              f"(the intrinsics' size), got {px.dtype} {px.shape}")


class Camera(_Device):
    """A depth camera that captures point clouds (real: RealSense, Zivid) and, for calibration, grey
    images in the same frame (`capture_image`)."""

    def capture_image(self) -> IntensityImage:
        """Capture one grey image in the point clouds' frame, with its intrinsics (blocking).

        Raises:
            HardwareError: this camera gives no such image (the default).
            DeviceNotConnectedError, TimeoutError, ConnectionLostError: as `capture`.
        """
        raise HardwareError(f"{self} gives no intensity image, so it cannot be hand-eye calibrated here")

    @abc.abstractmethod
    def capture(self) -> PointCloud:
        """Capture one point cloud (blocking).

        Raises:
            DeviceNotConnectedError: not connected.
            TimeoutError: no frame arrived within the configured timeout.
            ConnectionLostError: the camera disappeared.
        """
