"""One-shot execute-and-measure: find the agents, execute Θ, capture, score, report.

Against a task (``--task``): the loss against the task's target and the features at the task's
reference level. A bare skill (``--skill`` with a cell): there is no target, so there is no loss;
the camera measures the surface before the skill as well, and the features are taken against
that surface's mean height (the level an excavation digs into, and the level a levelling aims
at). Every capture is preceded by the move to the robot agent's camera-clear pose, so the camera
sees the soil, not the shovel.

The report folder holds the measured height map (``heights.npy``, ``heights.png`` with a colour
bar: next to the target and the difference, or next to the surface before and the change),
``features.json``, ``summary.json`` (loss or why there is none, request, acknowledgement, result)
and, with ``record``, a rosbag2 (MCAP) of everything that was said.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.transport import messages as m
from agents.transport.client import CelebiClient, Measurement
from agents.transport.recorder import Recorder, publish_own
from agents.transport.zenoh_config import ZenohSettings
from celebi.errors import ConfigError
from celebi.perception import HeightMapGrid
from celebi.report import new_run_folder
from celebi.skills import Skill
from celebi.tasks.task import Task

NO_TARGET = "no target: a bare skill has no target height map, so there is no loss"


@dataclass(frozen=True)
class Scoring:
    """What a measured height map is scored against: a task, or (bare skill) the surface before it."""

    kind: str
    grid: HeightMapGrid
    task: Task | None = None
    reference_m: float | None = None  # bare skill: the mean height measured before it

    def features(self, heights: np.ndarray):
        from celebi.features import excavation_features, levelling_features

        if self.task is not None:
            return self.task.features(heights)
        if self.kind == "excavate":
            return excavation_features(heights, self.grid, self.reference_m)
        return levelling_features(heights, self.grid, self.reference_m)

    def metrics_msg(self, heights: np.ndarray, request_id: str, round_index: int = 0, extra=None):
        extra = dict(extra or {})
        if self.task is None:
            loss, target = math.nan, m.no_features(self.kind)
            extra["reference_m"] = self.reference_m
        else:
            loss, target = self.task.loss(heights)[0], m.features_msg(self.task.target_features(), self.kind)
        return m.make(
            m.T.METRICS,
            header=m.header("container"),
            request_id=request_id,
            task=self.task.name if self.task is not None else "",
            round=round_index,
            loss_m=loss,
            features=m.features_msg(self.features(heights), self.kind),
            target_features=target,
            names=list(extra),
            values=np.array(list(extra.values()), dtype=float),
        )


def execute_measured(
    client: CelebiClient,
    skill: Skill,
    theta: np.ndarray,
    grid: HeightMapGrid,
    echo: Callable[[str], None] = print,
) -> tuple[object, object, Measurement]:
    """Execute the path of ``skill`` at Θ (this skill's: `CelebiClient.skill_request`), clear the
    camera's view and capture: (ack, result, measurement)."""
    from tqdm.auto import tqdm

    req = client.skill_request(skill, theta)
    bar = tqdm(total=100, desc=f"executing {req.request_id}", unit="%", leave=False)

    def progress(p) -> None:
        bar.n = int(round(100 * p.fraction))
        bar.refresh()

    with client.reserved():  # the skill, the clear move and the capture: no other client's motion between
        try:
            ack, result = client.execute(req, on_progress=progress)
        finally:
            bar.close()
        echo(
            f"executed {req.request_id}: {result.samples_sent} samples in {result.duration_s:.2f} s "
            f"(planned {ack.planned_duration_s:.2f} s, simulator {ack.simulated_duration_s:.2f} s)"
        )
        measurement = measure(client, grid, echo)
    return ack, result, measurement


def measure(client: CelebiClient, grid: HeightMapGrid, echo: Callable[[str], None] = print) -> Measurement:
    """The tool to the camera-clear pose, then a capture (which a simulated world answers once it
    has simulated every motion so far)."""
    echo("moving the tool out of the camera's view, capturing")
    t0 = time.perf_counter()
    measurement = client.measure(grid)
    echo(
        f"captured {len(measurement.points_camera)} points in {time.perf_counter() - t0:.1f} s "
        f"({100 * measurement.filled_fraction:.1f} % of the height map filled in)"
    )
    return measurement


def report_dir(out: Path | None, name: str) -> Path:
    """``out``, or a new folder ``runs/<name>-<date>-<time>`` (`celebi.report.new_run_folder`)."""
    return Path(out) if out is not None else new_run_folder(name)


def result_dict(ack, result) -> dict:
    return {
        "request_id": result.request_id,
        "status": int(result.status),
        "reason": result.reason,
        "samples_sent": int(result.samples_sent),
        "n_samples": int(result.n_samples),
        "duration_s": result.duration_s,
        "planned_duration_s": ack.planned_duration_s,
        "approach_duration_s": ack.approach_duration_s,
        "simulated_duration_s": ack.simulated_duration_s,
        "first_motion_delay_s": result.first_motion_delay_s,
        "late_cycles": int(result.late_cycles),
    }


def _skill_and_scoring(task_name: str | None, skill_name: str | None, cell: str | None):
    """The skill to execute and how to score it, from ``--task`` or ``--skill`` [``--cell``]."""
    from celebi.cell import DEFAULT_CELL, load_cell
    from celebi.perception import default_grid
    from celebi.skills import default_skill_config, make_skill

    if (task_name is None) == (skill_name is None):
        raise ConfigError("give either --task (scored against its target) or --skill (with --cell)")
    if task_name is not None:
        if cell is not None:
            raise ConfigError("--cell goes with --skill; a task names its own cell")
        task = Task.load(task_name)
        return task.skill, Scoring(task.kind, task.grid, task), f"execute-{task.name}"
    if skill_name not in ("excavate", "level"):
        raise ConfigError(f"--skill must be 'excavate' or 'level', got {skill_name!r}")
    c = load_cell(cell if cell is not None else DEFAULT_CELL)
    skill = make_skill(default_skill_config(skill_name), c)
    return skill, Scoring(skill_name, default_grid(c.container.size[:2])), f"execute-{skill_name}"


class Terminated(SystemExit):
    """SIGTERM arrived: the command ends as on Ctrl-C (bags closed, the client's token gone, so a
    robot still moving for it stops), with exit status 143 (128 + SIGTERM)."""


@contextlib.contextmanager
def sigterm_ends_cleanly():
    """Within the block SIGTERM (a service manager's stop, `kill`) raises `Terminated` in the main
    thread, so every ``finally`` runs — the recorder's close above all — instead of the process
    dying with its bag half written."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminate(signum, frame):
        raise Terminated(128 + signum)

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _dry_run(settings: ZenohSettings, prefix: str, skill: Skill, theta: np.ndarray, report: Path,
             wait_s: float, echo: Callable[[str], None]) -> Path:
    """The robot plans Θ's path, checks it and publishes the trajectory; nothing moves or is captured."""
    with sigterm_ends_cleanly(), CelebiClient(settings, prefix) as client:
        client.wait_for(("robot",), timeout_s=wait_s)
        ack, result = client.execute(client.skill_request(skill, theta, plan_only=True))
    echo(f"dry run {ack.request_id}: {ack.n_samples} samples, {ack.planned_duration_s:.2f} s (approach "
         f"{ack.approach_duration_s:.2f} s) planned and checked; nothing moved")
    report.mkdir(parents=True, exist_ok=True)
    summary = {"skill": skill.name, "theta": np.asarray(theta).tolist(), "dry_run": True,
               "execution": result_dict(ack, result)}
    (report / "summary.json").write_text(json.dumps(summary, indent=2))
    return report


def execute_and_measure(
    settings: ZenohSettings,
    prefix: str,
    theta: np.ndarray,
    *,
    task_name: str | None = None,
    skill_name: str | None = None,
    cell: str | None = None,
    out: Path | None = None,
    record: Path | None = None,
    wait_s: float = 10.0,
    echo: Callable[[str], None] = print,
    dry_run: bool = False,
) -> Path:
    """The `celebi-agent execute` command; returns the report folder."""
    from agents.loop_plots import save_change_plot
    from celebi.tasks.plots import save_height_map_png

    skill, scoring, name = _skill_and_scoring(task_name, skill_name, cell)
    skill.plan(theta)  # bad Θ fails here, naming the parameter, before anything is sent
    report = report_dir(out, name)
    if dry_run:
        return _dry_run(settings, prefix, skill, theta, report, wait_s, echo)
    before = None
    with sigterm_ends_cleanly(), CelebiClient(settings, prefix) as client:
        client.wait_for(("robot", "camera"), timeout_s=wait_s)
        recorder = Recorder(client.session, client.keys, record).start() if record is not None else None
        try:
            if scoring.task is None:  # a bare skill is measured against the surface it starts from
                before = measure(client, scoring.grid, echo).heights
                scoring = Scoring(scoring.kind, scoring.grid, reference_m=float(np.mean(before)))
            ack, result, meas = execute_measured(client, skill, theta, scoring.grid, echo)
            metrics = scoring.metrics_msg(meas.heights, result.request_id)
            publish_own(client.session, client.keys, "measure/metrics", metrics, recorder)
        finally:
            if recorder is not None:
                recorder.stop()
    report.mkdir(parents=True, exist_ok=True)
    np.save(report / "heights.npy", meas.heights)
    measured = m.features_dict(metrics.features)
    if scoring.task is not None:
        loss = metrics.loss_m
        save_height_map_png(
            report / "heights.png",
            meas.heights,
            scoring.grid,
            target=scoring.task.target,
            title=f"{scoring.task.name} measured: loss {loss * 1e3:.2f} mm",
        )
        target = m.features_dict(metrics.target_features)
        features = {"kind": scoring.kind, "measured": measured, "target": target}
        score = f"loss {loss * 1e3:.2f} mm, features {measured} (target {target})"
    else:
        loss = None
        np.save(report / "before.npy", before)
        ref = scoring.reference_m
        save_change_plot(report / "heights.png", before, meas.heights, scoring.grid, f"{skill.name} at Θ")
        features = {"kind": scoring.kind, "measured": measured, "target": None, "reference_m": ref}
        score = f"{NO_TARGET}; features {measured} against the surface before it ({ref * 1e3:.1f} mm)"
    (report / "features.json").write_text(json.dumps(features, indent=2))
    summary = {
        "task": scoring.task.name if scoring.task is not None else None,
        "skill": skill.name,
        "theta": np.asarray(theta).tolist(),
        "loss_m": loss,
        "loss_note": None if scoring.task is not None else NO_TARGET,
        "filled_fraction": meas.filled_fraction,
        "camera_pose_source": meas.pose_source,
        "execution": result_dict(ack, result),
        "bag": str(record) if record is not None else None,
    }
    (report / "summary.json").write_text(json.dumps(summary, indent=2))
    echo(f"{name.removeprefix('execute-')}: {score}")
    return report
