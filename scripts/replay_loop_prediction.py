"""A loop round's predictions made again from what its report kept: once over the loop's fixed
``[model] samplings`` and once read until the floor is met (`celebi.tasks.reading.rollout_to_floor`,
``max_samplings`` / ``max_floor_mm``), both timings, with the floor, loss and time of each.

    .venv/bin/python scripts/replay_loop_prediction.py                  # the committed levelling round
    .venv/bin/python scripts/replay_loop_prediction.py REPORT --round 2 --out DIR

REPORT is a loop's (or the demo's) report folder: the round's ``round.json`` (its Θ, phase and the
soil it predicted with), the measurement it started from (``measured_initial.npy`` or the previous
round's ``measured.npy``) and, for the demo, ``calibrated-cell.toml`` (the cell its model and robot
path used; the packaged cell otherwise). The model is rebuilt as the loop builds it (the packaged loop
config's ``[model]``, the start soils seeded by the round's index), so the fixed reading repeats the
round's recorded floor to rounding (Taichi's thread pool). The default REPORT is
docs/data/loop_prediction_replay/: the inputs of the demo's levelling round whose ideal-timing
prediction read at 0.352 mm with 8 samplings (2026-12-25, at 197046c), and ``replay.json``, what this
script wrote from them.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).parents[1]
DEFAULT = ROOT / "docs" / "data" / "loop_prediction_replay"


def round_dir(report: Path, index: int) -> Path:
    found = sorted(report.glob(f"round-{index}-*"))
    if not found:
        raise SystemExit(f"{report} has no round-{index}-* folder")
    return found[0]


def main() -> None:
    from agents.loop import level_task_from, load_loop_config, loop_hardware, model_scene
    from agents.loop_model import SoilModel
    from celebi.identify.parameters import apply_values
    from celebi.perception.floor import format_floor
    from celebi.tasks import Task

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("report", nargs="?", type=Path, default=DEFAULT)
    parser.add_argument("--round", type=int, default=2, help="the round whose predictions are made again")
    parser.add_argument("--task", default="excavate-1", help="the loop's excavation task")
    parser.add_argument("--out", type=Path, default=None, help="where replay.json goes (default: REPORT)")
    args = parser.parse_args()
    report, out = args.report, args.out or args.report
    record = json.loads((round_dir(report, args.round) / "round.json").read_text())
    before = (report / "measured_initial.npy" if args.round == 1
              else round_dir(report, args.round - 1) / "measured.npy")
    measured = np.load(before)

    config = load_loop_config()
    demo_cell = report / "calibrated-cell.toml"
    hardware = loop_hardware(config, demo_cell if demo_cell.is_file() else None)
    task = Task.load(args.task)
    scene = model_scene(task, hardware, config)
    model = SoilModel.of_loop(config, scene, hardware)
    try:
        phase_task = task
        if record["phase"] == "level":  # the levelling task the loop built from this measurement
            first_level = min(int(p.name.split("-")[1]) for p in report.glob("round-*-level"))
            start = model.restart_from(measured, task.grid, seed=first_level)
            phase_task = level_task_from(measured, start, task, Path(tempfile.mkdtemp()) / "level-task")
        apply_values(model.sim, record["model_soil"] or {})
        model.restart_from(measured, task.grid, seed=args.round, samplings=config.model.samplings)
        phase_task = phase_task.read_on(model.scene)
        theta = np.asarray(record["theta"], dtype=float)
        m = config.model
        rows: dict = {"report": str(report.relative_to(ROOT) if report.is_relative_to(ROOT) else report),
                      "round": args.round, "phase": record["phase"], "theta": theta.tolist(),
                      "model": {"samplings": m.samplings, "max_samplings": m.max_samplings,
                                "max_floor_mm": m.max_floor_mm},
                      "recorded_floor_m": {"ideal": record["prediction_floor_ideal_m"],
                                           "planned": record["prediction_floor_planned_m"]}}
        for timing in ("ideal", "planned"):
            planned = timing == "planned"
            t0 = time.perf_counter()
            fixed = model.predict(phase_task, theta, planned=planned)
            t1 = time.perf_counter()
            grown = model.predict(phase_task, theta, planned=planned, **m.floor_reading())
            t2 = time.perf_counter()
            rows[timing] = {
                "fixed": {"samplings": fixed.samplings, "floor_m": fixed.floor_m, "loss_m": fixed.loss,
                          "wall_s": t1 - t0},
                "to_floor": {"samplings": grown.samplings, "floor_m": grown.floor_m, "loss_m": grown.loss,
                             "wall_s": t2 - t1},
                "mean_map_change_m": float(np.abs(fixed.heights - grown.heights).mean()),
            }
            print(f"{timing}: {fixed.samplings} samplings {format_floor(fixed.floor_m)} ({t1 - t0:.0f} s); "
                  f"read to the floor: {grown.samplings} samplings {format_floor(grown.floor_m)} "
                  f"({t2 - t1:.0f} s)", flush=True)
    finally:
        model.close()
    out.mkdir(parents=True, exist_ok=True)
    (out / "replay.json").write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {out / 'replay.json'}")


if __name__ == "__main__":
    main()
