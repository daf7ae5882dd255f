"""Cost of the comparison: rollout and epoch times per profile, the ACE estimation, the whole
8 × 5 × 4 experiment, written to docs/benchmarks.md (block ``optim``).

    python -m celebi.experiments.bench [--profiles cpu,default] [--epochs 20] [--repeats 3]

Each profile is measured in its own process (its own Taichi runtime and compile), excavate-1 and
level-1 at Θ = 0 from an environment sample: one warm-up of each kind, then the median of three
forward and of two gradient rollouts. The projections multiply these by the run counts; they
assume the machine as loaded as it was during the measurement (the load average is printed).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

import numpy as np

from celebi.report import update_benchmarks_doc


def measure(profile_name: str, repeats: int = 3) -> dict:
    from celebi.experiments.runner import simulator_for
    from celebi.tasks import rollout, rollout_with_grad
    from celebi.tasks.environment import EnvironmentSample
    from celebi.tasks.profiles import load_profile

    profile = load_profile(profile_name)
    profile.ensure_tasks()
    out = {"profile": profile_name}
    for name in ("excavate-1", "level-1"):
        task = profile.task(name)
        sim = simulator_for(task)
        theta, env = np.zeros(task.skill.n_params), EnvironmentSample(0)
        rollout(task, theta, sim, env=env)
        rollout_with_grad(task, theta, sim, env=env)

        def timed(fn, task=task, sim=sim, theta=theta, env=env):
            t0, c0 = time.perf_counter(), time.process_time()
            fn(task, theta, sim, env=env)
            return time.perf_counter() - t0, time.process_time() - c0

        fwd = [timed(rollout) for _ in range(repeats)]
        grad = [timed(rollout_with_grad) for _ in range(max(1, repeats - 1))]
        steps = task.skill.plan(theta).controls().horizon
        out[name] = {"forward_s": statistics.median(w for w, _ in fwd),
                     "gradient_s": statistics.median(w for w, _ in grad),
                     "forward_cpu_s": statistics.median(c for _, c in fwd),
                     "gradient_cpu_s": statistics.median(c for _, c in grad),
                     "particles": sim.n_particles, "substeps": sim.scene.time.substeps, "steps": steps}
    return out


def project(m: dict, epochs: int, seeds: int = 5, kind: str = "") -> dict:
    """Seconds (wall, or CPU with ``kind="_cpu"``) for the maps and the comparison (4 excavation +
    4 levelling tasks), one worker."""
    ex, lv = m["excavate-1"], m["level-1"]
    per_task = {k: seeds * (3 * epochs * v[f"gradient{kind}_s"] + epochs * v[f"forward{kind}_s"]) for k, v in
                (("excavate", ex), ("level", lv))}
    maps = 75 * ex[f"forward{kind}_s"] + 4 * 60 * lv[f"forward{kind}_s"]
    return {"maps_s": maps, "runs_s": 4 * per_task["excavate"] + 4 * per_task["level"],
            "total_s": maps + 4 * per_task["excavate"] + 4 * per_task["level"]}


def _hours(s: float) -> str:
    return f"{s / 3600:.1f} h" if s >= 3600 else f"{s / 60:.0f} min"


def markdown(results: list[dict], epochs: int, repeats: int = 3) -> str:
    load = os.getloadavg()[0]
    lines = ["## Optimiser comparison cost (`python -m celebi.experiments.bench`)", "",
             f"{platform.machine()}, {os.cpu_count()} CPUs, load average {load:.2f} at the end (other "
             "engineers' jobs included), Taichi CPU backend, float32. Θ = 0 from environment sample 0; "
             f"median of {repeats} forward / {max(1, repeats - 1)} gradient rollouts after a warm-up.", "",
             "| profile | task | particles | steps × substeps | forward (CPU) | gradient, fwd + bwd (CPU) "
             "| ratio |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        for name in ("excavate-1", "level-1"):
            v = r[name]
            lines.append(f"| {r['profile']} | {name} | {v['particles']:,} | {v['steps']} × {v['substeps']} | "
                         f"{v['forward_s']:.1f} s ({v['forward_cpu_s']:.1f} s) | "
                         f"{v['gradient_s']:.1f} s ({v['gradient_cpu_s']:.1f} s) | "
                         f"{v['gradient_s'] / v['forward_s']:.1f} |")
    lines += ["", f"Projected cost of the full comparison (8 tasks × 5 seeds × 4 methods, {epochs} epochs; "
              "3 gradient methods at one gradient rollout per epoch, CMA-ES at one forward rollout per "
              "epoch; the 5 causal maps: 75 + 4 × 60 forward rollouts), one worker:", "",
              "| profile | causal maps | runs | total, wall at this load | CPU time (all threads) | "
              "alone on 2 cores ≈ CPU / 2 |", "|---|---|---|---|---|---|"]
    for r in results:
        p, c = project(r, epochs), project(r, epochs, kind="_cpu")
        lines.append(f"| {r['profile']} | {_hours(p['maps_s'])} | {_hours(p['runs_s'])} | "
                     f"{_hours(p['total_s'])} | {_hours(c['total_s'])} | **{_hours(c['total_s'] / 2)}** |")
    lines += ["", "CPU time counts every thread of the process (Taichi's CPU backend runs on all cores), so "
              "on a shared machine it is the figure that says what the work costs alone; "
              "'alone on 2 cores' assumes both cores kept busy (two pool workers, or one run's threads)."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profiles", default="cpu,default")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--doc", default="docs/benchmarks.md")
    parser.add_argument("--repeats", type=int, default=3, help="forward repeats (gradient: one fewer)")
    parser.add_argument("--one", help=argparse.SUPPRESS)   # internal: measure one profile, print JSON
    args = parser.parse_args(argv)
    if args.one:
        print("RESULT " + json.dumps(measure(args.one, args.repeats)), flush=True)
        return
    results = []
    for name in args.profiles.split(","):
        proc = subprocess.run([sys.executable, "-m", "celebi.experiments.bench", "--one", name,
                               "--repeats", str(args.repeats)],
                              capture_output=True, text=True, check=True)
        line = next(x for x in proc.stdout.splitlines() if x.startswith("RESULT "))
        results.append(json.loads(line[len("RESULT "):]))
        print(json.dumps(results[-1]), flush=True)
    text = markdown(results, args.epochs, args.repeats)
    print(text)
    update_benchmarks_doc("optim", text, args.doc)


if __name__ == "__main__":
    main()
