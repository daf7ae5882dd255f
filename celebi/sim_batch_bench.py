"""`celebi sim bench --batch`: what a batch of environments buys (`Simulator(n_envs=B)`), written to
the "batch" block of docs/benchmarks.md.

Per batch size B, on a scene: throughput in environment-substeps per second, forward and forward +
backward, relative to B = 1 in the same run, and the simulator's memory per environment. Before it,
the share of a B = 1 substep that a batch can remove: a substep's fixed cost (kernel launches and the
per-step work in Python) measured on a near-empty scene of the same solver settings, over the B = 1
substep of the scene; with that share s, Amdahl's bound on the speed-up is 1 / ((1 − s) + s / B).
Each scene runs in a fresh process that builds every size, compiles it, then times the sizes in
turn, three rounds (alternating their order), the best of each: a slow phase of a shared machine
hits every size alike.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from rich.console import Console

from celebi.report import update_benchmarks_doc
from celebi.sim_bench import _in_child
from celebi.tasks.rollout import BATCH_SIZES

SIZES = BATCH_SIZES  # every layout `celebi.tasks.rollout.default_batch_size` may choose
DATA = Path("docs/data/batch_benchmark.json")
# the tape budget per environment where the scene's own (1 GB) would hold every size of one process
# beyond the machine's memory: the default scene's dig keeps 8 of its 40 steps whole
TAPE_MB = {"default": 256.0}
DIG_STEPS = (15, 25)  # steps down into the soil, then along it (0.1 m/s)


def _dig(scene) -> np.ndarray:
    """Down 1.5 cm into the soil from its surface, then 2.5 cm along x (0.1 m/s), every step simulated."""
    v = 0.1 * scene.time.dt
    down, along = DIG_STEPS
    u = np.zeros((down + along, 6))
    u[:down, 2] = -v
    u[down:, 0] = v
    return u


def _bench_scene(name: str, overrides: dict | None = None):
    """The scene (a packaged scene, or a profile's), with the tool at the soil's surface and every step
    simulated."""
    from celebi.sim import load_scene, with_overrides
    from celebi.tasks.profiles import load_profile

    scene = load_scene() if name == "default" else load_profile(name).scene_config()
    size, top = scene.container.size, scene.soil.box_max[2]
    tool = {"position": [size[0] * 0.25, size[1] / 2, top + 0.005], "rotvec": [0.0, 0.0, 0.0]}
    solver = {"free_air_skip": False, "sleep": False}
    return with_overrides(scene, tool=tool, solver=solver, **(overrides or {}))


def scene_rates(scene_name: str, sizes: tuple[int, ...], arch: str, repeats: int = 3,
                tape_memory_mb: float | None = None) -> list[dict]:
    """Forward and forward + backward wall time of a dig in a batch of each size (each environment
    its own soil sampling), all sizes built in this process and measured in turn, ``repeats`` rounds
    after a first run that compiles: the best of each, so that a slow phase of a shared machine hits
    every size alike. ``tape_memory_mb``: the scene's tape budget per environment (None: the scene's)."""
    from celebi.sim import Simulator, with_overrides
    from celebi.sim.sampling import sample_box

    scene = _bench_scene(scene_name)
    if tape_memory_mb is not None:
        scene = with_overrides(scene, solver={"tape_memory_mb": tape_memory_mb})
    soil, u = scene.soil, _dig(scene)
    samplings = [
        sample_box(soil.box_min, soil.box_max, scene.lattice_spacing, soil.jitter, soil.seed + e)[0]
        for e in range(max(sizes))
    ]
    sims = {B: Simulator(scene, arch=arch, n_envs=B) for B in sizes}
    seeds = {B: [np.ones((sims[B].n_particles, 3))] * B for B in sizes}
    for B, sim in sims.items():  # compiles everything
        sim.reset(samplings[:B])
        sim.run_batch(u, requires_grad=True)
        sim.backward_batch(seeds[B])
    forward: dict[int, list[float]] = {B: [] for B in sizes}
    gradient: dict[int, list[float]] = {B: [] for B in sizes}
    for r in range(repeats):
        for B in sizes if r % 2 == 0 else sizes[::-1]:
            sim = sims[B]
            sim.reset(samplings[:B])
            t0 = time.perf_counter()
            sim.run_batch(u)
            forward[B].append(time.perf_counter() - t0)
            sim.reset(samplings[:B])
            t0 = time.perf_counter()
            sim.run_batch(u, requires_grad=True)
            sim.backward_batch(seeds[B])
            gradient[B].append(time.perf_counter() - t0)
    rows = []
    for B, sim in sims.items():
        substeps = B * len(u) * scene.time.substeps
        rows.append({
            "n_envs": B, "particles": sim.n_particles, "substeps": substeps,
            "forward_s": min(forward[B]), "gradient_s": min(gradient[B]),
            "forward_rate": substeps / min(forward[B]), "gradient_rate": substeps / min(gradient[B]),
            "memory_per_env_bytes": sum(sim.memory_bytes().values()) / B,
        })
        sim.close()
    return rows


def fixed_cost(scene_name: str, arch: str) -> dict:
    """Wall time of the same dig on a near-empty scene (a 6 × 4 cm container, 24 particles) with the same
    time step and tool, the tool 20 cm above it (no contact work): what a substep and a step cost
    whatever their work — kernel launches, the per-step work in Python — which a batch shares out."""
    from celebi.sim import Simulator, with_overrides

    scene = _bench_scene(scene_name)
    tiny = with_overrides(
        scene,
        container={"size": [0.06, 0.04, 0.04]},
        soil={"box_min": [0.0, 0.0, 0.0], "box_max": [0.06, 0.04, 0.01], "particles_per_cell": 1},
        grid={"dx": 0.01},
        tool={"position": [0.015, 0.02, 0.2]},
    )
    sim = Simulator(tiny, arch=arch)
    u = _dig(scene)
    sim.run(u)
    times = []
    for _ in range(3):
        sim.reset()
        t0 = time.perf_counter()
        sim.run(u)
        times.append(time.perf_counter() - t0)
    sim.close()
    return {"forward_s": min(times), "substeps": len(u) * scene.time.substeps}


def run_batch_benchmark(
    scenes: tuple[str, ...] = ("cpu", "default"),
    sizes: tuple[int, ...] = SIZES,
    arch: str = "auto",
    doc=None,
    console: Console | None = None,
    data: str | Path | None = DATA,
) -> dict:
    """Measure every scene at every size, print and write the block."""
    console = console or Console()
    results: dict = {}
    load_before = os.getloadavg()
    for name in scenes:
        with console.status(f"{name}: a substep's fixed cost ..."):
            fixed = _in_child(fixed_cost, name, arch)
        with console.status(f"{name}: batches of {', '.join(map(str, sizes))} ..."):
            rows = _in_child(scene_rates, name, tuple(sizes), arch, 3, TAPE_MB.get(name))
        results[name] = {"fixed": fixed, "rows": rows, "tape_memory_mb": TAPE_MB.get(name)}
    markdown = render(results, arch)
    console.print(markdown)
    update_benchmarks_doc("batch", markdown, *([doc] if doc else []))
    data = Path(data) if data is not None else None
    if data is not None:  # the run's numbers, and how busy the machine was (a shared one is noisy)
        data.parent.mkdir(parents=True, exist_ok=True)
        data.write_text(json.dumps({"arch": arch, "sizes": list(sizes), "load_average_before": load_before,
                                    "load_average_after": os.getloadavg(), "scenes": results}, indent=1))
        console.print(f"data: {data}")
    return results


def render(results: dict, arch: str) -> str:
    import platform

    lines = [
        "## Batches of environments (`celebi sim bench --batch`)",
        "",
        f"{platform.machine()}, backend {arch}; one dig (1.5 cm down into the soil, 2.5 cm along it, every "
        "step simulated; each environment its own soil sampling) per environment. Throughput: "
        "environment-substeps per second, relative to B = 1 in the same run. Bound: Amdahl's, from the "
        "share s of a B = 1 substep that is fixed cost (the same dig on a near-empty scene: launches and "
        "per-step Python), 1 / ((1 − s) + s / B). Memory: the simulator's fields, checkpoints and tape "
        "per environment.",
        "",
    ]
    for name, r in results.items():
        rows, fixed = r["rows"], r["fixed"]
        base = rows[0]
        s = min(1.0, (fixed["forward_s"] / fixed["substeps"]) / (base["forward_s"] / base["substeps"]))
        tape = r.get("tape_memory_mb")
        tape = "" if tape is None else f"; tape budget {tape:.0f} MB per environment"
        lines += [
            f"**{name} scene** ({base['particles']:,} particles per environment; fixed share of a B = 1 "
            f"forward substep s = {s:.2f}{tape})",
            "",
            "| B | forward (env-substeps/s) | × B = 1 | bound | of bound "
            "| forward + backward (env-substeps/s) | × B = 1 | memory per environment |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for row in rows:
            B = row["n_envs"]
            bound = 1.0 / ((1.0 - s) + s / B)
            fwd = row["forward_rate"] / base["forward_rate"]
            grad = row["gradient_rate"] / base["gradient_rate"]
            memory = row["memory_per_env_bytes"] / 2**20
            lines.append(
                f"| {B} | {row['forward_rate']:,.0f} | {fwd:.2f} | {bound:.2f} | {fwd / bound:.0%} | "
                f"{row['gradient_rate']:,.0f} | {grad:.2f} | {memory:.1f} MB |"
            )
        lines.append("")
    return "\n".join(lines)
