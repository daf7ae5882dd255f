"""The optimiser's model of the soil in the closed loop: a simulator that restarts from measurements.

Each round the model's soil is rebuilt from the measured height map (`celebi.perception`
reconstruction). The particle count is held at the scene's own (a new count recompiles every
Taichi kernel, minutes on a CPU) and so is the particle volume, so the soil's mass is conserved
from round to round whatever the reconstruction's small volume error: the reconstructed lattice
is subsampled to that count (or built finer first when it has too few sites).

The model predicts a skill two ways: with the paper's ideal timing (the skill's fixed-velocity
controls, the one with a gradient, dL/dΘ, used by the optimiser) and with the robot's planned
trajectory (`hw.plan_skill`'s jerk-limited joint samples, through FK, resampled at the
simulator's control step) — the timing the robot really executes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from celebi.geometry import Pose
from celebi.perception import HeightMapGrid, SoilSurface, l1_loss, particles_from_height_map
from celebi.perception.floor import reading_floor
from celebi.perception.reconstruct import fit_columns_to_surface
from celebi.skills import Skill
from hw import plan_skill
from hw.config import HardwareConfig
from hw.kinematics import CellKinematics, load_model
from sim_mocks.tool_motion import controls_from_poses, resample_indices


def reconstruct_fixed_count(heights: np.ndarray, grid: HeightMapGrid, scene, n: int, seed: int) -> np.ndarray:
    """``n`` particles below the surface ``heights``: the scene's lattice reconstruction, made finer
    in steps of 1 % of the spacing until it holds at least ``n`` sites and then thinned at random to
    ``n`` (a lattice with a few per cent of its sites missing, not a random packing: a random subset
    of a much finer lattice compacts by millimetres when the model settles it), its columns fitted
    again so that the model's surface (the scene's particle volume) reads ``heights``."""
    rng = np.random.default_rng(seed)
    surface = SoilSurface.of_scene(scene, grid)
    for shrink in np.linspace(1.0, 0.5, 51):
        x = particles_from_height_map(heights, grid, dx=scene.grid.dx * shrink,
                                      particles_per_cell=scene.soil.particles_per_cell,
                                      jitter=scene.soil.jitter, seed=seed)
        if len(x) >= n:
            kept = x[np.sort(rng.choice(len(x), n, replace=False))]
            return fit_columns_to_surface(kept, heights, surface)
    raise ValueError(f"the measured surface holds fewer than {n} particle sites even at half the spacing")


@dataclass
class Prediction:
    """A predicted height map and its loss; ``floor_m``: how far two such predictions from other
    samplings of the model's soil would differ (`celebi.perception.floor`)."""

    heights: np.ndarray
    loss: float
    grad_theta: np.ndarray | None = None
    floor_m: float | None = None


class SoilModel:
    """One simulator of ``scene`` with the scene's particle count, restarted per round."""

    def __init__(
        self,
        scene,
        grid: HeightMapGrid,
        hardware: HardwareConfig,
        *,
        arch: str = "cpu",
        precision: str = "f32",
        kernel_spacings: float = 1.0,
    ):
        from celebi.sim import Simulator

        self.scene, self.grid, self.hardware = scene, grid, hardware
        self.sim = Simulator(scene, arch=arch, precision=precision)
        self.n = self.sim.n_particles
        self.height_map = SoilSurface.of_scene(scene, grid, kernel_spacings)
        self.start = self.sim.particles()
        self.starts = [self.start]
        self.kin = CellKinematics(
            load_model(hardware.cell.shovel.flange_T_tool), hardware.cell.container.base_T_container
        )

    def restart_from(self, heights: np.ndarray, seed: int = 0, samplings: int = 1) -> np.ndarray:
        """Rebuild the model's soil from a measured height map, ``samplings`` ways (the first, from
        ``seed``, is the one the optimiser rolls out; `predict_mean` reads all); returns the first."""
        self.starts = [reconstruct_fixed_count(heights, self.grid, self.scene, self.n, seed + 1000 * k)
                       for k in range(samplings)]
        self.start = self.starts[0]
        return self.start

    def predict_mean(self, skill: Skill, theta, target: np.ndarray, planned: bool = False) -> Prediction:
        """The mean predicted height map over the samplings of the last restart (ideal or planned
        timing), its loss, and its floor (of the mean, or the measured single-reading floor)."""
        run = self.predict_planned if planned else self.predict
        maps = [run(skill, theta, target, start=start).heights for start in self.starts]
        heights = np.mean(maps, axis=0)
        return Prediction(heights, l1_loss(heights, target)[0], floor_m=reading_floor(maps, self.scene))

    def predict(self, skill: Skill, theta, target: np.ndarray, with_grad: bool = False,
                start: np.ndarray | None = None) -> Prediction:
        """Ideal timing: the skill's controls, from ``start`` (default: the first rebuilt soil); with
        ``with_grad`` also dL/dΘ (step counts held constant)."""
        plan = skill.plan(theta)
        controls = plan.controls()
        self.sim.reset(particles=self.start if start is None else start, tool_pose=plan.start)
        x = np.asarray(self.sim.run(controls.controls, requires_grad=with_grad).x, dtype=float)
        if not with_grad:
            h = self.height_map.heights(x)
            return Prediction(h, l1_loss(h, target)[0])
        h, vjp = self.height_map.heights_and_vjp(x)
        loss, dL_dh = l1_loss(h, target)
        grads = self.sim.backward(vjp(dL_dh))
        return Prediction(h, loss, controls.chain(np.asarray(grads.controls, dtype=float)))

    def predict_planned(self, skill: Skill, theta, target: np.ndarray,
                        start: np.ndarray | None = None) -> Prediction:
        """Planned timing: FK of the robot's planned joint samples, resampled at the control step,
        from ``start`` (default: the first rebuilt soil)."""
        traj = plan_skill(skill.waypoints(theta), self.hardware).trajectory
        dt = self.scene.time.dt
        poses = np.stack(
            [self.kin.container_T_tool(q) for q in traj.q[resample_indices(len(traj), traj.dt_s, dt)]]
        )
        self.sim.reset(particles=self.start if start is None else start, tool_pose=Pose.from_matrix(poses[0]))
        x = np.asarray(self.sim.run(controls_from_poses(poses)).x, dtype=float)
        h = self.height_map.heights(x)
        return Prediction(h, l1_loss(h, target)[0])
