"""Executions from a simulated world of known soil: what tests and the identification study fit.

A `Push` is a plain tool path (the simulator knows no skills, and neither needs this module): the
blade, tilted by ``tilt_deg`` about the tool's y axis (the blade's width), comes down vertically
``clearance_m`` above the soil's top at ``x_start_m``, goes ``depth_m`` into it, pushes
``length_m`` along x and lifts back out, at ``speed_m_s``. `simulate_execution` runs it in a world
simulator (its own sampling of the soil, its own parameters) and records what a camera on that
world would hand identification: the surface before and after (the yardstick's `SoilSurface`,
the definition the model reads too) and the path.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field
from scipy.spatial.transform import Rotation

from celebi.config_io import ConfigModel
from celebi.geometry import Pose
from celebi.identify.execution import Execution
from celebi.identify.parameters import current_values
from celebi.perception.grid import HeightMapGrid
from celebi.perception.surface import SoilSurface
from celebi.sim.kinematics import controls_from_poses


class Push(ConfigModel):
    """A straight push (metres, container frame; see the module docstring)."""

    x_start_m: float = Field(ge=0.0)
    y_m: float = Field(ge=0.0)
    depth_m: float = Field(gt=0.0, le=0.2)
    length_m: float = Field(gt=0.0, le=1.0)
    tilt_deg: float = Field(0.0, ge=-60.0, le=60.0)
    speed_m_s: float = Field(0.1, gt=0.0, le=1.0)
    clearance_m: float = Field(0.01, ge=0.0, le=0.1)

    def poses(self, soil_top_m: float, dt_s: float) -> np.ndarray:
        """Tool poses (T+1, 4, 4) every ``dt_s`` along the push over soil whose top is ``soil_top_m``."""
        R = Rotation.from_euler("y", self.tilt_deg, degrees=True).as_matrix()
        above = soil_top_m + self.clearance_m
        bottom = soil_top_m - self.depth_m
        corners = [np.array([self.x_start_m, self.y_m, above]), np.array([self.x_start_m, self.y_m, bottom]),
                   np.array([self.x_start_m + self.length_m, self.y_m, bottom]),
                   np.array([self.x_start_m + self.length_m, self.y_m, above])]
        step = self.speed_m_s * dt_s
        points = [corners[0]]
        for a, b in zip(corners[:-1], corners[1:], strict=True):
            n = max(1, math.ceil(np.linalg.norm(b - a) / step - 1e-9))
            points.extend(a + (b - a) * (i / n) for i in range(1, n + 1))
        poses = np.tile(np.eye(4), (len(points), 1, 1))
        poses[:, :3, :3] = R
        poses[:, :3, 3] = np.array(points)
        return poses


def simulate_execution(world, push: Push, grid: HeightMapGrid, name: str = "execution") -> Execution:
    """``push`` run in the simulator ``world`` from its own settled soil (`Simulator.reset`), measured
    on ``grid`` with the world's soil surface; the world's parameters go into ``meta``."""
    surface = SoilSurface.of_scene(world.scene, grid)
    world.reset()
    before = surface.heights(world.particles())
    poses = push.poses(float(before.max()), world.scene.time.dt)
    world.reset(tool_pose=Pose.from_matrix(poses[0]))
    after = surface.heights(world.run(controls_from_poses(poses)).x)
    meta = {"source": "simulated world", "world": current_values(world), "push": push.model_dump()}
    return Execution(name=name, grid=grid, heights_before=before, heights_after=after, tool_poses=poses,
                     dt_s=world.scene.time.dt, meta=meta)
