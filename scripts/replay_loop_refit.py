"""A loop round's soil refit made again from its report, as the loop makes it (the packaged loop
config's ``[identify]`` and ``[model]``, the round's execution read from its bag), with the number of
reconstructions whose gradient the steps follow changed: does a step on fewer draws fit as well?

    .venv/bin/python scripts/replay_loop_refit.py REPORT --gradient-samplings 2 --out OUT.json

REPORT is a demo's (or a loop's) report folder holding ``measured_initial.npy``, ``round-1-*/bag``
and, for the demo, ``calibrated-cell.toml``; the fit starts from the cell's soil as the loop's does,
and is seeded by the round's index. The JSON written is the fit's `IdentificationResult` (what a
round's ``identification.json`` holds) with its wall time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main() -> None:
    from agents.loop import load_loop_config, loop_hardware, model_scene
    from agents.loop_model import SoilModel
    from agents.recorded_executions import executions_from_bag
    from celebi.tasks import Task

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("report", type=Path)
    parser.add_argument("--gradient-samplings", type=int, default=None,
                        help="draws the steps' gradient reads (default: the loop config's)")
    parser.add_argument("--task", default="excavate-1", help="the loop's excavation task")
    parser.add_argument("--out", type=Path, required=True, help="the JSON to write")
    args = parser.parse_args()
    report = args.report
    config = load_loop_config()
    identify = config.identify
    if args.gradient_samplings is not None:
        identify = identify.replace(gradient_samplings=args.gradient_samplings)
    demo_cell = report / "calibrated-cell.toml"
    hardware = loop_hardware(config, demo_cell if demo_cell.is_file() else None)
    task = Task.load(args.task)
    scene = model_scene(task, hardware, config)
    [bag] = sorted(report.glob("round-1-*/bag"))
    before = np.load(report / "measured_initial.npy")
    executions = executions_from_bag(bag, task.grid, scene.time.dt, heights_before=before)
    model = SoilModel.of_loop(config, scene, hardware)
    try:
        t0 = time.perf_counter()
        fit = model.refit(executions[:1], identify.identify_config(seed=1))
        wall = time.perf_counter() - t0
    finally:
        model.close()
    data = json.loads(fit.model_dump_json())
    data["wall_s"] = wall
    data["replay"] = {"report": str(report), "gradient_samplings": identify.gradient_samplings,
                      "samplings": identify.samplings}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(data, indent=2) + "\n")
    print(f"{identify.gradient_samplings} of {identify.samplings} draws: fit loss "
          f"{fit.loss_start_m * 1e3:.3f} → {fit.loss_fit_m * 1e3:.3f} mm, floor {fit.floor_m * 1e3:.3f} mm, "
          f"{', '.join(f'{k} {v:.3g}' for k, v in fit.values.items())}; {wall:.0f} s; wrote {args.out}")


if __name__ == "__main__":
    main()
