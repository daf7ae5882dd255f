"""Configuration of the simulated hardware (``sim_mocks/defaults/sim.toml``): world, robot, camera, faults.

Strict `ConfigModel`s: an unknown key or a value out of range is a `ConfigError` naming it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from celebi.config_io import ConfigModel, load_config_over_defaults
from celebi.errors import ConfigError
from celebi.geometry import Pose
from hw.config import Vec6

DEFAULT_SIM_CONFIG = Path(__file__).with_name("defaults") / "sim.toml"
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class WorldConfig(ConfigModel):
    """The soil world: a `celebi.sim` scene with its own material and sampling, in its own process."""

    address: str = "127.0.0.1:7449"
    scene: str = "default"
    arch: Literal["cpu", "cuda", "auto"] = "cpu"
    precision: Literal["f32", "f64"] = "f32"
    # one CPU thread: the same motions give bit-identical soil (tests); else every core, to keep up
    deterministic: bool = False
    start_timeout_s: Positive = 600.0  # the first start compiles the kernels: minutes on a loaded machine
    # The world yields the CPU to the agents' 500 Hz loops: it may lag, they may not. Absolute: a world
    # started by an agent that already runs at nice 5 (e.g. under `nice -n 5 pytest`) runs at 10, not
    # 15, so it is not starved by other nice-10 jobs of the machine.
    nice: Annotated[int, Field(ge=0, le=19)] = 10
    scene_overrides: dict[str, dict] = Field(default_factory=dict)
    # Motion the world holds before simulating it, in control steps (one tool pose each; 30000 is 5 min
    # of motion at 10 ms, ~4 MB). A world this far behind holds the simulated robot back until it catches
    # up (backpressure on the robot's stream): a motion is never dropped, and the backlog never grows.
    max_backlog_steps: Annotated[int, Field(ge=1, le=10_000_000)] = 30_000

    @property
    def host_port(self) -> tuple[str, int]:
        host, _, port = self.address.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"world.address must be 'host:port', got {self.address!r}")
        return host, int(port)


class RobotFaults(ConfigModel):
    latency_s: NonNegative = 0.0
    crash_after_samples: Annotated[int, Field(ge=-1)] = -1
    protective_stop_after_samples: Annotated[int, Field(ge=-1)] = -1


class SimRobotSettings(ConfigModel):
    start_q_rad: Vec6 = (0.323, -1.38, -2.0199, -1.3125, 1.5708, -1.2478)
    start_tolerance_rad: Positive = 0.01
    # A stop brakes each joint along the path at most this hard (UR5eConfig's default for servoStop);
    # the whole acceleration stays within the joint limits of the hardware config.
    stop_deceleration_radps2: Positive = 2.0
    faults: RobotFaults = RobotFaults()


class CameraFaults(ConfigModel):
    latency_s: NonNegative = 0.0
    drop_every_n: Annotated[int, Field(ge=0)] = 0


class SimCameraSettings(ConfigModel):
    """A pinhole depth camera; its mount is the cell's (optical frame: z forward, x right, y down)."""

    width_px: Annotated[int, Field(ge=8, le=4096)] = 160
    height_px: Annotated[int, Field(ge=8, le=4096)] = 120
    fx_px: Positive = 300.0
    fy_px: Positive = 300.0
    depth_noise_m: NonNegative = 0.0005
    missing_fraction: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.02
    seed: Annotated[int, Field(ge=0)] = 0
    surface_cell_m: Positive = 0.0025
    # the container's walls as the camera sees them (their tops: the rim; 0: not rendered, only the soil)
    wall_thickness_m: NonNegative = 0.0
    image_noise: Annotated[float, Field(ge=0.0, le=50.0)] = 2.0  # grey levels (of 255), the intensity image's
    faults: CameraFaults = CameraFaults()


class TruthConfig(ConfigModel):
    """The simulated cell's *true* frames: the nominal ones of ``cell`` (a packaged name or cell TOML;
    None: the agents' own cell) with these errors, each in its own frame
    (``base_T_camera_true = base_T_camera @ camera_error``, likewise the container and the board on
    the tool). The world, the simulated camera's rendering and the simulated robot's effect on the
    soil use the truth; everything else — planning, the camera's reported pose, the loop's model —
    uses the cell the agents read, as on a real cell, so a calibration error shows and can be
    measured. Pin ``cell`` when the agents will read a calibrated cell file, so the truth stays put."""

    cell: str | None = None
    camera_error: Pose = Pose()
    container_error: Pose = Pose()
    board_error: Pose = Pose()


class SimConfig(ConfigModel):
    world: WorldConfig = WorldConfig()
    robot: SimRobotSettings = SimRobotSettings()
    camera: SimCameraSettings = SimCameraSettings()
    truth: TruthConfig = TruthConfig()


def load_sim_config(path: str | Path | None = None) -> SimConfig:
    """The simulated-hardware TOML: the packaged ``sim_mocks/defaults/sim.toml`` with the file at
    ``path`` laid over it, table by table (a file lists only what differs from the default)."""
    return load_config_over_defaults(SimConfig, DEFAULT_SIM_CONFIG, path, "simulated hardware config")
