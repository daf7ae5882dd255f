"""Calibration end to end: the agents as processes over Zenoh on loopback, the packaged (miscalibrated)
simulated cell, `celebi-agent calibrate ...` as a user runs it; then the camera agent on the calibrated
cell file measures the world's true surface far better than before.

``.venv/bin/python -m pytest tests/agents/test_calibration_e2e.py -q -p no:xdist``
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from agents.sim_cell import start_agent, start_sim_cell
from calibration.hand_eye import pose_difference
from celebi.cell import load_cell
from celebi.perception import HeightMapGrid, SoilSurface
from sim_mocks.config import load_sim_config
from sim_mocks.truth import true_frames
from sim_mocks.world import WorldClient
from tests.agents.conftest import COARSE_WORLD

# a D435-like view (960 × 540, 77° wide) and the container's walls; the truth stays the packaged one:
# the camera mount ~1 cm and 2° off the cell's, the container a few mm; the coarse world (frames, not soil)
SIM = (COARSE_WORLD + "[camera]\nwidth_px = 960\nheight_px = 540\nfx_px = 690.0\nfy_px = 690.0\n"
       "wall_thickness_m = 0.008\n")


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agents.cli", *args], capture_output=True, text=True,
                          timeout=600)


def _surface_error_m(client, world: WorldClient, grid: HeightMapGrid) -> float:
    """Mean |measured − true| height over the grid's inside (1 cm from the walls, whose inner faces the
    camera sees too): the camera's height map against the world's surface."""
    measured = client.measure(grid).heights
    state = world.state()
    true = SoilSurface(grid, state.spacing_m).heights(state.particles)
    xs, ys = grid.cell_centres()
    inside = ((xs > 0.01) & (xs < xs.max() - 0.01))[:, None] & ((ys > 0.01) & (ys < ys.max() - 0.01))[None, :]
    return float(np.mean(np.abs(measured - true)[inside]))


@pytest.mark.slow  # ~80 s: agents start, status and stop, 8 board views, a cloud, 5 pivot poses, a restart
def test_calibrating_the_default_simulated_cell_recovers_its_true_frames_and_fixes_the_height_map(tmp_path):
    file, reports = tmp_path / "lab-cell.toml", tmp_path / "reports"
    cell_before = load_cell()
    grid = HeightMapGrid.covering(cell_before.container.size[:2], 0.005)
    with start_sim_cell(tmp_path / "cell", "celebi/calibration-e2e", camera_extra="preview_rate_hz = 0.0",
                        sim_extra=SIM) as cell:
        sim = load_sim_config(cell.folder / "sim.toml")
        truth = true_frames(sim.truth, cell_before)
        world = WorldClient(sim.world, timeout_s=30.0)
        try:
            with cell.client() as client:
                before = _surface_error_m(client, world, grid)

            status = _cli("status", *cell.cli_args())
            assert status.returncode == 0 and "agents alive: camera, robot" in status.stdout, status.stderr
            assert "robot: connected ready" in status.stdout
            digest = cell_before.digest()
            assert f"robot agent's cell: {digest} (nothing calibrated)" in status.stdout
            assert f"camera agent's cell: {digest}" in status.stdout and "warning" not in status.stdout
            stopped = _cli("stop", "--reason", "bring-up check", *cell.cli_args())
            assert stopped.returncode == 0 and "robot: connected ready" in stopped.stdout, stopped.stderr

            refused = _cli("calibrate", "container", "--file", str(file), "--out", str(reports / "c0"),
                           *cell.cli_args())
            assert refused.returncode == 1 and "'hand_eye_first' failed" in refused.stderr
            assert not file.exists(), "a failed check writes nothing"

            he = _cli("calibrate", "hand-eye", "--file", str(file), "--views", "8", "--out",
                      str(reports / "he"), *cell.cli_args())
            assert he.returncode == 0, he.stderr[-3000:]
            summary = json.loads((reports / "he" / "summary.json").read_text())
            assert summary["passed"] and {m["method"] for m in summary["methods"]} == {
                "tsai", "park", "horaud", "andreff", "daniilidis"}
            assert (reports / "he" / "residuals.png").stat().st_size > 0
            assert (reports / "he" / "detections.png").stat().st_size > 0

            co = _cli("calibrate", "container", "--file", str(file), "--out", str(reports / "c"),
                      *cell.cli_args())
            assert co.returncode == 0, co.stderr[-3000:]
            assert (reports / "c" / "plane_fit.png").stat().st_size > 0

            tcp = _cli("calibrate", "tcp", "--planned", "--poses", "5", "--file", str(file), "--out",
                       str(reports / "tcp"), *cell.cli_args())
            assert tcp.returncode == 0, tcp.stderr[-3000:]

            calibrated = load_cell(file)
            for name, got, want in (
                ("camera", calibrated.camera.base_T_camera, truth.base_T_camera),
                ("container", calibrated.container.base_T_container, truth.base_T_container),
                ("board", calibrated.board.tool_T_board, truth.tool_T_board),
            ):
                mm, deg = pose_difference(got.matrix(), want.matrix())
                assert mm < 2.0 and deg < 0.5, (name, mm, deg)
            assert set(calibrated.calibration) == {"hand_eye", "container", "tcp"}
            tcp_mm = np.linalg.norm(np.subtract(calibrated.shovel.flange_T_tool.position,
                                                cell_before.shovel.flange_T_tool.position)) * 1e3
            assert tcp_mm < 0.5, "the planned pivot about the robot's own TCP finds that TCP"

            # the camera agent on the calibration file: its height maps now match the world
            assert cell.stop("camera") == 0
            toml = cell.folder / "camera.toml"
            toml.write_text(toml.read_text() + f'cell = "{file}"\n')
            cell.procs["camera"] = start_agent("camera", toml, cell.endpoints["camera"],
                                               cell.log("camera-calibrated"))
            cell.wait_until_up(timeout_s=60.0)
            with cell.client() as client:
                after = _surface_error_m(client, world, grid)
                assert client.capture(grid).pose_source.startswith("hand-eye calibration")
                cells = client.cells()
                assert cells["camera"]["digest"] == calibrated.digest() != cells["robot"]["digest"]
                assert set(cells["camera"]["calibrated"]) == {"hand_eye", "container", "tcp"}
            status = _cli("status", *cell.cli_args())
            assert "warning: the agents run different cells" in status.stdout
        finally:
            world.close()
    assert before > 0.004, f"the miscalibrated cell's height map is visibly off: {before * 1e3:.2f} mm"
    assert after < 0.3 * before and after < 0.0015, (before, after)
