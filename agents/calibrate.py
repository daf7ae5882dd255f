"""`celebi-agent calibrate ...`: a cell's frames measured through its agents, into its calibration file.

Each run is a thin composition of the client and the solvers of `calibration`: the robot agent
moves the tool through a pose plan (each pose a short waypoint path, planned and safety-checked by
the agent like any motion) while this client holds the robot and the camera (`CelebiClient.reserved`),
the camera agent answers images or clouds, and the solver's result is written into the one
calibration file (a cell TOML, `calibration.cell_file`) only when every check passed; otherwise a
`CalibrationError` names the failed check (exit status 1) and the file is left as it was. Every
run leaves a report folder: ``summary.json`` and its plots.

- ``hand-eye``: the board on the tool seen from `calibration.plan.hand_eye_poses`; the robot's pose
  of each view from its measured joints (forward kinematics with the cell's TCP).
- ``container``: one cloud of the flat-filled container from the camera-clear pose, brought into the
  base with the calibration file's camera mount (hand-eye first).
- ``tcp``: the pivot method, the tip held on one point — by the operator jogging the arm
  (interactive, a real cell) or, ``planned``, by the robot pivoting about its own TCP (a check of
  the TCP against the arm's kinematics, which is what a simulated cell can offer).
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agents.transport.client import CelebiClient
from agents.transport.errors import ExecutionError, RequestRefusedError
from agents.transport.zenoh_config import ZenohSettings
from calibration import (
    CalibrationError,
    ContainerSettings,
    HandEyeSettings,
    HandEyeView,
    board_pose,
    detect_board,
    fit_container,
    solve_hand_eye,
    solve_pivot,
    write_calibration,
)
from calibration.hand_eye import pose_difference
from calibration.plan import hand_eye_poses, pivot_poses
from calibration.tcp import PivotSettings
from celebi.cell import DEFAULT_CELL, Cell, cell_path, load_cell
from celebi.config_io import read_toml
from celebi.geometry import Pose, Waypoint, WaypointPath
from celebi.perception import HeightMapGrid

logger = logging.getLogger(__name__)
VIEW_SPEED_MPS, VIEW_SPEED_RADPS = 0.08, 0.6  # slow: a calibration is no race, and the arm settles
ABOVE_M = 0.02  # each pose is reached straight down from this far above it
#: a measured camera mount further than this from the nominal one is a wrong board or a wrong cell
MAX_MOUNT_CHANGE = (0.05, 10.0)  # m, deg


@dataclass
class CalibrationRun:
    """Where a calibration talks (``zenoh``, ``prefix``), the cell the agents run (``cell``: a
    packaged name or a cell TOML), the calibration file it writes (``file``) and its report folder."""

    zenoh: ZenohSettings
    prefix: str
    cell: str
    file: Path
    report: Path
    wait_s: float = 10.0
    echo: Callable[[str], None] = print
    summary: dict = field(default_factory=dict)

    def load(self) -> Cell:
        """The cell: the calibration file if it exists (earlier calibrations), else ``cell``."""
        return load_cell(self.file) if self.file.is_file() else load_cell(self.cell)

    def base_tables(self) -> dict:
        """What a new calibration file starts from: the tables of the cell the agents run (a cell file
        lies over the default cell only, so a packaged cell other than the default, or a cell TOML
        other than the file itself, is copied in)."""
        ref = Path(self.cell)
        if ref.suffix == ".toml":
            return {} if ref.resolve() == self.file.resolve() else read_toml(ref, "cell")
        if ref.name == DEFAULT_CELL:
            return {}
        return read_toml(cell_path(ref), "cell")

    def finish(self, name: str, summary: dict, error: CalibrationError | None = None) -> None:
        self.report.mkdir(parents=True, exist_ok=True)
        summary = {"calibration": name, "file": str(self.file), "passed": error is None,
                   "failed_check": None if error is None else error.check,
                   "message": None if error is None else str(error), **summary}
        (self.report / "summary.json").write_text(json.dumps(summary, indent=2, default=_json))
        self.summary = summary


def _json(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")


def _progress(items, desc: str):
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="pose", file=sys.stderr, leave=True)


def pose_path(pose: Pose, stage: str, dt_s: float = 0.01) -> WaypointPath:
    """A pose of a plan as a path: straight down onto it from `ABOVE_M` above (container frame)."""
    above = Pose((pose.position[0], pose.position[1], pose.position[2] + ABOVE_M), pose.rotvec)
    return WaypointPath("calibration", (Waypoint(above, "above"), Waypoint(pose, stage)), VIEW_SPEED_MPS,
                        VIEW_SPEED_RADPS, dt_s)


class Kinematics:
    """The robot's measured joints as the flange's and the tool's pose in the base (the cell's TCP)."""

    def __init__(self, cell: Cell):
        from hw.kinematics import CellKinematics, load_model

        self.kin = CellKinematics(load_model(cell.shovel.flange_T_tool), cell.container.base_T_container)
        self.flange_T_tool = cell.shovel.flange_T_tool.matrix()

    def base_T_flange(self, q) -> np.ndarray:
        return self.kin.base_T_flange(np.asarray(q, dtype=float))

    def base_T_tool(self, q) -> np.ndarray:
        return self.base_T_flange(q) @ self.flange_T_tool


def _go(client: CelebiClient, path: WaypointPath) -> str:
    """Move along ``path``; "" when it got there, else why not (a refusal, an incomplete execution)."""
    try:
        client.execute(client.request(path=path))
    except RequestRefusedError as e:
        return f"refused: {e}"
    except ExecutionError as e:
        return f"did not complete: {e}"
    return ""


# ------------------------------------------------------------------------------------------ hand-eye


def run_hand_eye(run: CalibrationRun, n_views: int = 12, settings: HandEyeSettings | None = None) -> Cell:
    """Views of the board along the hand-eye plan, solved, checked, written; returns the new cell."""
    settings = settings or HandEyeSettings()
    from agents.calibrate_plots import plot_detection, plot_view_residuals

    cell = run.load()
    kin = Kinematics(cell)
    views, skipped, intrinsics, shown = [], {}, None, None
    with CelebiClient(run.zenoh, run.prefix) as client:
        client.wait_for(timeout_s=run.wait_s)
        client.check_same_cell()
        with client.reserved(lease_s=120.0):
            for i, pose in enumerate(_progress(hand_eye_poses(cell, n_views), "hand-eye views")):
                name = f"view-{i:02d}"
                why = _go(client, pose_path(pose, name))
                if why:
                    skipped[name] = why
                    continue
                q = np.asarray(client.robot_status().q, dtype=float)
                image = client.image()
                intrinsics = image.intrinsics
                det = detect_board(image.pixels, cell.board)
                views.append(HandEyeView(name, kin.base_T_tool(q), det, board_pose(det, intrinsics)))
                if shown is None and len(det):
                    shown = (name, image.pixels, det)
            _go_clear(client)
    summary: dict = {"skipped": skipped, "board": cell.board.model_dump(mode="json")}
    if shown is not None:
        plot_detection(run.report / "detections.png", *shown)
    try:
        if intrinsics is None:
            raise CalibrationError("min_views", f"no pose of the plan was reached: {skipped}")
        result = solve_hand_eye(views, intrinsics, settings)
        mm, deg = pose_difference(result.base_T_camera, cell.camera.base_T_camera.matrix())
        summary.update(_hand_eye_summary(result, mm, deg))
        plot_view_residuals(run.report / "residuals.png", result)
        if mm > MAX_MOUNT_CHANGE[0] * 1e3 or deg > MAX_MOUNT_CHANGE[1]:
            limit_mm, limit_deg = MAX_MOUNT_CHANGE[0] * 1e3, MAX_MOUNT_CHANGE[1]
            raise CalibrationError("mount_change", f"the measured mount is {mm:.0f} mm and {deg:.1f}° from "
                                                   f"the cell's nominal one (at most {limit_mm:g} mm, "
                                                   f"{limit_deg:g}°): wrong board, cell or camera")
    except CalibrationError as e:
        if skipped:
            e.args = (f"{e}; poses not reached: {skipped}",)
        run.finish("hand_eye", summary, e)
        raise
    used = result.used
    record = {"method": result.method, "views": len(used), "residuals": {
        "reprojection_rms_px": result.rms_px, "worst_view_rms_px": max(v.rms_px for v in used),
        "board_offset_rms_mm": float(np.sqrt(np.mean([v.board_offset_mm**2 for v in used])))}}
    board = Pose.from_matrix(result.tool_T_board)
    new = write_calibration(run.file, "hand_eye", Pose.from_matrix(result.base_T_camera), record,
                            base=run.base_tables(), also={"board": {"tool_T_board": board.to_dict()}})
    run.finish("hand_eye", summary)
    _echo_hand_eye(run, result, mm, deg)
    return new


def _hand_eye_summary(result, mm: float, deg: float) -> dict:
    return {
        "method": result.method,
        "reprojection_rms_px": result.rms_px,
        "base_T_camera": Pose.from_matrix(result.base_T_camera).to_dict(),
        "tool_T_board": Pose.from_matrix(result.tool_T_board).to_dict(),
        "change_from_nominal": {"mm": mm, "deg": deg},
        "views": [vars(v) for v in result.views],
        "methods": [{"method": r.method, "rms_px": r.rms_px, "mm_from_result": d[0], "deg_from_result": d[1]}
                    for r, d in zip(result.methods, result.method_spread().values(), strict=True)],
    }


def _echo_hand_eye(run: CalibrationRun, result, mm: float, deg: float) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="hand-eye: the methods on the same views (reprojection through the chain)")
    for col in ("method", "RMS px", "mm from result", "° from result"):
        table.add_column(col)
    for r, (dmm, ddeg) in zip(result.methods, result.method_spread().values(), strict=True):
        table.add_row(r.method, f"{r.rms_px:.3f}", f"{dmm:.2f}", f"{ddeg:.3f}")
    Console(file=sys.stderr).print(table)
    dropped = [f"{v.name} ({v.rejected})" for v in result.views if v.rejected]
    run.echo(f"hand-eye: {result.method}, {len(result.used)} views, {result.rms_px:.3f} px RMS; the camera "
             f"mount moved {mm:.1f} mm and {deg:.2f}° from the nominal one")
    if dropped:
        run.echo("dropped: " + "; ".join(dropped))
    run.echo(f"wrote {run.file} (report: {run.report})")


def _go_clear(client: CelebiClient) -> None:
    try:
        client.execute(client.request(clear=True))
    except (RequestRefusedError, ExecutionError) as e:
        logger.warning("could not move to the camera-clear pose: %s", e)


# ----------------------------------------------------------------------------------------- container


def run_container(run: CalibrationRun, settings: ContainerSettings | None = None,
                  nominal_camera: bool = False) -> Cell:
    """One cloud of the flat-filled container from the camera-clear pose, fitted, checked, written."""
    settings = settings or ContainerSettings()
    from agents.calibrate_plots import plot_plane_fit

    cell = run.load()
    summary: dict = {"camera_pose_source": cell.camera_pose_source()}
    try:
        if "hand_eye" not in cell.calibration and not nominal_camera:
            raise CalibrationError("hand_eye_first", f"{run.file} has no hand-eye calibration, so the cloud "
                                                     "would be placed by the nominal camera mount: run "
                                                     "`celebi-agent calibrate hand-eye` first (or "
                                                     "--nominal-camera)")
        grid = HeightMapGrid.covering(cell.container.size[:2], 0.005)
        with CelebiClient(run.zenoh, run.prefix) as client:
            client.wait_for(timeout_s=run.wait_s)
            client.check_same_cell()
            measurement = client.measure(grid)
        points = cell.camera.base_T_camera.apply(measurement.points_camera.astype(float))
        summary["points"] = len(points)
        summary["agent_pose_source"] = measurement.pose_source
        result = fit_container(points, cell, settings)
        plot_plane_fit(run.report / "plane_fit.png", result, cell)
        mm, deg = pose_difference(result.base_T_container, cell.container.base_T_container.matrix())
        summary.update({
            "base_T_container": Pose.from_matrix(result.base_T_container).to_dict(),
            "size_m": result.size_m, "surface_height_m": result.surface_height_m,
            "plane_sigma_m": result.plane_sigma_m, "plane_inliers": result.plane_inliers,
            "rim_points": result.rim_points, "floor_from": result.floor_from,
            "change_from_before": {"mm": mm, "deg": deg},
            "grid": {"origin_m": [0.0, 0.0], "axes": "container x, y",
                     "size_m": list(cell.container.size[:2])},
        })
    except CalibrationError as e:
        run.finish("container", summary, e)
        raise
    record = {"method": f"Open3D RANSAC plane + inner rectangle; floor from the {result.floor_from}",
              "views": 1, "residuals": {"plane_sigma_m": result.plane_sigma_m,
                                        "length_error_m": result.size_m[0] - cell.container.size[0],
                                        "width_error_m": result.size_m[1] - cell.container.size[1]}}
    new = write_calibration(run.file, "container", Pose.from_matrix(result.base_T_container), record,
                            base=run.base_tables())
    run.finish("container", summary)
    run.echo(f"container: inner {result.size_m[0] * 1e3:.1f} × {result.size_m[1] * 1e3:.1f} mm, surface "
             f"σ {result.plane_sigma_m * 1e3:.2f} mm, floor from the {result.floor_from}; the frame moved "
             f"{mm:.1f} mm and {deg:.2f}°")
    run.echo(f"wrote {run.file} (report: {run.report})")
    return new


# ----------------------------------------------------------------------------------------------- tcp


def run_tcp(run: CalibrationRun, planned: bool, n_poses: int = 6, point_m=None,
            settings: PivotSettings | None = None, ask: Callable[[str], str] = input) -> Cell:
    """The pivot method: flange poses with the tip on one point (jogged by the operator, or
    ``planned``: the robot pivoting about its TCP at ``point_m``, container frame), solved, written."""
    settings = settings or PivotSettings()
    cell = run.load()
    kin = Kinematics(cell)
    size = cell.container.size
    point = point_m if point_m is not None else (size[0] / 2, size[1] / 2, size[2] + 0.06)
    flanges, skipped = [], {}
    with CelebiClient(run.zenoh, run.prefix) as client:
        client.wait_for(timeout_s=run.wait_s)
        client.check_same_cell()
        if planned:
            with client.reserved(lease_s=120.0):
                for i, pose in enumerate(_progress(pivot_poses(point, n_poses), "pivot poses")):
                    why = _go(client, pose_path(pose, f"pivot-{i}"))
                    if why:
                        skipped[f"pivot-{i}"] = why
                        continue
                    flanges.append(kin.base_T_flange(client.robot_status().q))
                _go_clear(client)
        else:
            run.echo("Fix a sharp pointer above the container. For each pose: jog the arm (freedrive) so "
                     "that the shovel's tip touches the pointer, each time tilted another way (20° or more), "
                     "then press Enter here.")
            for i in range(n_poses):
                ask(f"pose {i + 1}/{n_poses}: tip on the pointer? Enter ")
                flanges.append(kin.base_T_flange(client.robot_status().q))
    summary: dict = {"mode": "planned" if planned else "interactive", "skipped": skipped}
    try:
        result = solve_pivot(flanges, cell.shovel.flange_T_tool, settings)
    except CalibrationError as e:
        run.finish("tcp", summary, e)
        raise
    summary.update({"flange_T_tool": result.flange_T_tool.to_dict(), "residuals_m": result.residuals_m,
                    "rms_m": result.rms_m, "cad_difference_m": result.cad_difference_m,
                    "pivot_point_base_m": result.pivot_point_m})
    record = {"method": f"pivot ({summary['mode']}), CAD orientation", "views": len(flanges),
              "residuals": {"rms_m": result.rms_m, "worst_m": float(result.residuals_m.max()),
                            "cad_difference_m": result.cad_difference_m}}
    new = write_calibration(run.file, "tcp", result.flange_T_tool, record, base=run.base_tables())
    run.finish("tcp", summary)
    run.echo(f"tcp: {np.round(np.asarray(result.flange_T_tool.position) * 1e3, 2).tolist()} mm, "
             f"{result.rms_m * 1e3:.3f} mm RMS over {len(flanges)} poses, "
             f"{result.cad_difference_m * 1e3:.2f} mm from the CAD flange_T_tool")
    run.echo(f"wrote {run.file} (report: {run.report})")
    return new
