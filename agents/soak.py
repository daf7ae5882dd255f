"""Soak: many execute-and-measure cycles through simulated agents, previews at full rate.

`python -m agents.soak --cycles 200` starts a simulated cell (the robot and camera agents as
processes, the camera's preview at its highest rate, 30 Hz, subscribed to by the soaking client),
then runs ``--cycles`` execute-and-measure cycles (`agents.execute.execute_measured`: a skill at
a Θ drawn per cycle, the move to the camera-clear pose, a capture) and samples per cycle the
resident memory of every process of the cell (robot agent, its planning worker, the simulated
world, camera agent, this client), the recorder's queue, the previews received, the time of the
cycle and its result. It writes ``docs/data/soak.json`` and the "soak" block of
docs/benchmarks.md (growth of each process's memory over the run, the longest queue, failed
cycles). The suite runs a short version (tests/agents/test_soak.py).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from agents.execute import execute_measured
from agents.sim_cell import start_sim_cell
from agents.transport import messages as m
from agents.transport.client import CelebiClient
from agents.transport.recorder import Recorder
from celebi.cell import load_cell
from celebi.perception import default_grid
from celebi.report import update_benchmarks_doc
from celebi.skills import default_skill_config, make_skill

PREVIEW_HZ = 30.0  # the camera agent's highest preview rate (agents.devices.config)
DATA = Path("docs/data/soak.json")


def _processes(cell) -> dict[str, object]:
    import psutil

    robot, camera = (psutil.Process(cell.procs[k].pid) for k in ("robot", "camera"))
    out = {"robot agent": robot, "camera agent": camera, "client": psutil.Process()}
    for child in robot.children(recursive=True):
        cmd = " ".join(child.cmdline())
        out["world" if "world_process" in cmd else "planning worker" if "multiprocessing" in cmd else
            f"robot child {child.pid}"] = child
    return out


def soak(cycles: int, folder: Path, record: bool = False, seed: int = 0, progress: bool = True,
         preview_hz: float = PREVIEW_HZ) -> dict:
    """Run the cycles; returns {"cycles": one row per cycle, "summary": ...}."""
    from tqdm.auto import tqdm

    cell = start_sim_cell(folder / "cell", "celebi/soak", camera_extra=f"preview_rate_hz = {preview_hz}")
    rows: list[dict] = []
    previews = {"n": 0}
    lock = threading.Lock()

    def on_preview(_sample) -> None:
        with lock:
            previews["n"] += 1

    rng = np.random.default_rng(seed)
    skill = make_skill(default_skill_config("excavate"), load_cell())
    grid = default_grid()
    with cell, CelebiClient(cell.settings, cell.prefix) as client:
        sub = client.session.declare_subscriber(client.keys("camera/preview"), on_preview)
        recorder = Recorder(client.session, client.keys, folder / "bag").start() if record else None
        procs = _processes(cell)
        try:
            for i in tqdm(range(cycles), desc="soak", unit="cycle", disable=not progress):
                theta = rng.uniform(-0.5, 0.5, skill.n_params)
                t0 = time.perf_counter()
                status, error = m.msg_class(m.T.EXECUTE_RESULT).STATUS_FAILED, ""
                try:
                    _, result, meas = execute_measured(client, skill, theta, grid, echo=lambda _: None)
                    status = int(result.status)
                    assert meas.heights.shape == grid.shape
                except Exception as e:  # a soak records a failed cycle and goes on
                    error = f"{type(e).__name__}: {e}"
                with lock:
                    seen = previews["n"]
                rows.append({
                    "cycle": i, "wall_s": time.perf_counter() - t0, "status": status, "error": error,
                    "previews": seen, "recorder_queue": recorder._queue.qsize() if recorder else 0,
                    "rss_mb": {name: p.memory_info().rss / 1e6 for name, p in procs.items()},
                })
        finally:
            if recorder is not None:
                recorder.stop()
            sub.undeclare()
    return {"cycles": rows, "summary": summary(rows), "preview_hz": preview_hz, "record": record}


def summary(rows: list[dict]) -> dict:
    """Per process its memory after the first cycle and at the end; the cycles that failed."""
    first, last = rows[0]["rss_mb"], rows[-1]["rss_mb"]
    return {
        "cycles": len(rows),
        "failed": [r["cycle"] for r in rows if r["status"] != 0],
        "median_cycle_s": float(np.median([r["wall_s"] for r in rows])),
        "previews": rows[-1]["previews"],
        "previews_per_s": rows[-1]["previews"] / sum(r["wall_s"] for r in rows),
        "max_recorder_queue": max(r["recorder_queue"] for r in rows),
        "rss_mb": {k: {"after_first": first[k], "end": last[k], "growth": last[k] - first[k]} for k in last},
    }


def markdown(data: dict) -> str:
    s = data["summary"]
    lines = [
        "### Soak (`python -m agents.soak`)",
        "",
        f"{s['cycles']} execute-and-measure cycles through simulated agents (an excavation at a random Θ, "
        f"the clear move, a capture), the camera's preview at {data['preview_hz']:g} Hz subscribed to; "
        f"median cycle {s['median_cycle_s']:.1f} s; failed cycles: {len(s['failed'])}; previews received "
        f"{s['previews']} ({s['previews_per_s']:.1f} per s: what the simulated camera renders at most on "
        f"this machine); longest recorder queue {s['max_recorder_queue']} "
        f"({'recording' if data['record'] else 'not recording'}). Data: docs/data/soak.json.",
        "",
        "| process | memory after cycle 1 (MB) | at the end (MB) | growth (MB) |",
        "|---|---|---|---|",
    ]
    for name, r in s["rss_mb"].items():
        lines.append(f"| {name} | {r['after_first']:.0f} | {r['end']:.0f} | {r['growth']:+.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=200)
    parser.add_argument("--record", action="store_true", help="record a bag meanwhile (its queue is sampled)")
    parser.add_argument("--no-doc", action="store_true", help="print only; leave docs/ alone")
    parser.add_argument("--from-json", action="store_true", help=f"rewrite the block from {DATA} (no run)")
    args = parser.parse_args(argv)
    if args.from_json:
        data = json.loads(DATA.read_text())
        data["summary"] = summary(data["cycles"])
        DATA.write_text(json.dumps(data, indent=1) + "\n")
        update_benchmarks_doc("soak", markdown(data))
        print(markdown(data))
        return
    if args.cycles < 2:
        parser.error("--cycles must be >= 2")
    with tempfile.TemporaryDirectory() as d:
        data = soak(args.cycles, Path(d), record=args.record)
    print(markdown(data))
    if not args.no_doc:
        DATA.parent.mkdir(parents=True, exist_ok=True)
        DATA.write_text(json.dumps(data, indent=1) + "\n")
        update_benchmarks_doc("soak", markdown(data))


if __name__ == "__main__":
    main()
