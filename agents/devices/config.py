"""Agent configuration files (``agents/devices/defaults/robot.toml``, ``camera.toml``): strict `ConfigModel`s.

Paths inside a file are relative to that file. The hardware behind an agent is chosen by
``driver`` (``--sim`` forces "sim") and built through ``hw.devices`` from its config type, so the
agent code is the same for a UR5e and for the simulated one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from agents.transport.keys import DEFAULT_PREFIX, check_prefix
from celebi.config_io import ConfigModel, read_toml, validate_config
from celebi.errors import ConfigError
from celebi.geometry import Pose

DEFAULTS = Path(__file__).with_name("defaults")
Rate = Annotated[float, Field(gt=0.0, le=2000.0, allow_inf_nan=False)]


class _AgentConfig(ConfigModel):
    prefix: str = DEFAULT_PREFIX
    hardware_config: str | None = None  # hw settings incl. the cell (default: hw's packaged ones)
    cell: str | None = None  # a packaged cell name or a cell TOML: replaces the hardware file's own
    sim_config: str | None = None

    def hardware(self):
        from hw.config import load_hardware_config

        return load_hardware_config(self.hardware_config, cell=self.cell)

    def sim(self):
        from sim_mocks.config import load_sim_config

        return load_sim_config(self.sim_config)


class CameraClearConfig(ConfigModel):
    """Where the tool waits while the camera captures (container frame): out of the camera's view.

    The default parks the shovel 0.31 m beside the container's centre line, 0.20 m above its
    floor, outside the nominal camera's view, with the arm's links at least 5 cm from the camera
    mount (the earlier 0.25 m beside and 0.25 m up swung the first wrist into the mount's box, which
    the guard's arm check refuses); a lab with another camera mount sets its own.
    """

    pose: Pose = Pose((0.12, -0.25, 0.20))
    speed_mps: Annotated[float, Field(gt=0.0, le=0.25)] = 0.1  # the straight lift out of the container
    speed_radps: Annotated[float, Field(gt=0.0, le=1.5)] = 0.5


class RobotAgentConfig(_AgentConfig):
    driver: Literal["ur5e", "sim"] = "ur5e"
    joint_state_rate_hz: Rate = 500.0
    tf_rate_hz: Rate = 50.0
    progress_rate_hz: Rate = 20.0
    # SCHED_FIFO priority of the joint-state and motion threads (1-99; 0: the normal scheduler).
    # Needs CAP_SYS_NICE or an rtprio limit (e.g. `@realtime - rtprio 99` in limits.conf); without
    # it the agent warns and runs normally.
    realtime_priority: Annotated[int, Field(ge=0, le=99)] = 10
    camera_clear: CameraClearConfig = CameraClearConfig()
    ur5e: dict = Field(default_factory=lambda: {"host": "192.168.56.101"})

    def device(self, hardware):
        """The (unconnected) robot driver this config selects."""
        from hw.devices import make_robot

        if self.driver == "sim":
            from sim_mocks import SimUR5eConfig

            return make_robot(SimUR5eConfig(hardware=hardware, sim=self.sim()))
        from hw.ur5e import UR5eConfig

        for key, where in (("tcp", "[shovel.flange_T_tool] (the one the planner and the safety guard use; "
                                   "`celebi-agent calibrate tcp` measures it)"),
                           ("payload", "shovel mass_kg and mass_centre_m")):
            if key in self.ur5e:
                raise ConfigError(f"[ur5e] {key}: what is sent to the controller is the cell's {where}: "
                                  "remove it here")
        shovel = hardware.cell.shovel
        try:  # the controller's own TCP speed limits and planes then apply to the shovel's tip
            return make_robot(UR5eConfig(**self.ur5e, tcp=shovel.flange_T_tool, payload=shovel.payload()))
        except TypeError as e:
            raise ConfigError(f"[ur5e] {e}") from None


class CameraAgentConfig(_AgentConfig):
    driver: Literal["realsense", "zivid", "sim"] = "realsense"
    preview_rate_hz: Annotated[float, Field(ge=0.0, le=30.0)] = 1.0
    preview_points: Annotated[int, Field(ge=1)] = 2000
    # points within this distance of the container's inner walls are not soil: a camera sees the walls'
    # inner faces, and an edge cell's percentile would read the wall (up to its top)
    wall_margin_m: Annotated[float, Field(ge=0.0, le=0.02)] = 0.002
    realsense: dict = Field(default_factory=dict)
    zivid: dict = Field(default_factory=dict)

    def device(self, hardware):
        """The (unconnected) camera driver this config selects."""
        from hw.devices import make_camera

        if self.driver == "sim":
            from sim_mocks import SimDepthCameraConfig

            return make_camera(SimDepthCameraConfig(hardware=hardware, sim=self.sim()))
        settings = self.zivid if self.driver == "zivid" else self.realsense
        if "pose" in settings:
            raise ConfigError(f"[{self.driver}] pose: the camera's pose is the cell's [camera.base_T_camera] "
                              "(`celebi-agent calibrate hand-eye` measures it into the cell file the agents "
                              "read, --cell): remove it here")
        settings = {**settings, "pose": camera_pose(hardware.cell)}
        if self.driver == "zivid":
            from hw.cameras.zivid import ZividCameraConfig

            return make_camera(ZividCameraConfig(**settings))
        from hw.cameras.realsense import RealSenseCameraConfig

        return make_camera(RealSenseCameraConfig(**settings))


def camera_pose(cell):
    """The camera's pose as every camera driver of an agent reports it: the cell's mount, and whether
    it was calibrated (`celebi.cell.Cell.camera_pose_source`)."""
    from hw.protocols import CameraPose

    return CameraPose(source=cell.camera_pose_source(), parent_frame="base",
                      parent_T_camera=cell.camera.base_T_camera)


AGENT_CONFIGS: dict[str, type[RobotAgentConfig] | type[CameraAgentConfig]] = {
    "robot": RobotAgentConfig,
    "camera": CameraAgentConfig,
}


def load_agent_config(kind: str, path: Path | None = None, sim: bool = False, prefix: str | None = None,
                      cell: str | None = None):
    """The ``kind`` ("robot" or "camera") agent's TOML (default: the packaged one) with the command
    line's changes: ``sim`` forces the simulated driver, ``prefix`` and ``cell`` (a packaged name or a
    cell TOML, relative to the working directory) replace the file's."""
    cls = AGENT_CONFIGS[kind]
    path = Path(path) if path is not None else DEFAULTS / f"{kind}.toml"
    data = read_toml(path, f"{cls.__name__} file")
    for key in ("hardware_config", "sim_config"):
        if data.get(key) is not None:
            data[key] = str((path.parent / data[key]).resolve())
    if isinstance(data.get("cell"), str) and data["cell"].endswith(".toml"):
        data["cell"] = str((path.parent / data["cell"]).resolve())
    if cell is not None:
        data["cell"] = str(Path(cell).resolve()) if cell.endswith(".toml") else cell
    if prefix is not None:
        data["prefix"] = prefix
    if sim:
        data["driver"] = "sim"
    config = validate_config(cls, data, str(path))
    check_prefix(config.prefix)
    return config
