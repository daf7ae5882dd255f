"""`celebi sim bench`: the simulator's speed and memory figures, written to docs/benchmarks.md.

It lives above `celebi.sim` because its whole-excavation case plans the tool's path with a skill
(the simulator itself knows no skills); `celebi.cli`'s ``GROUP_COMMANDS`` adds it to ``celebi sim``.

Each measurement runs in a fresh process (spawned), so peak resident memory is the peak of that
measurement alone and Taichi's example, which initialises Taichi at import, cannot disturb ours.
Ratios compare figures taken in the same benchmark run on the same machine.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import resource
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console

from celebi.errors import ConfigError, exit_codes
from celebi.report import update_benchmarks_doc

MPM3D_MODULE = "taichi.examples.simulation.mpm3d"
GRADIENT_STEPS = 10  # control steps of the gradient-cost push
BLOCK = {
    "box_min": [0.0, 0.02, 0.0],
    "box_max": [0.16, 0.10, 0.08],
    "particles_per_cell": 8,
}  # 8,192 particles


def _in_child(fn, *args):
    """Run ``fn(*args)`` in a fresh spawned process and return its result."""
    with cf.ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()


def _peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _push_controls(steps: int, speed: float = 0.1, dt: float = 0.01) -> np.ndarray:
    u = np.zeros((steps, 6))
    u[:, 0] = speed * dt
    return u


def _scene(**sections):
    from celebi.sim import load_scene, with_overrides

    return with_overrides(load_scene(), **sections)


# ---------------------------------------------------------------------- measurements (child processes)


def mpm3d_rate(arch: str) -> dict:
    """Particle-substeps per second of Taichi's bundled mpm3d example (its own `substep`, 8,192 particles)."""
    import importlib

    from celebi.sim.runtime import ensure_runtime

    live = ensure_runtime(arch).arch  # probe CUDA safely, then let the example initialise Taichi itself
    os.environ["TI_ARCH"] = "cuda" if live == "cuda" else "x64"  # its ti.gpu would probe Vulkan/OpenGL
    import taichi as ti

    ti.reset()
    m = importlib.import_module(MPM3D_MODULE)
    m.init()
    for _ in range(20):
        m.substep()
    ti.sync()
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        m.substep()
    ti.sync()
    wall = time.perf_counter() - t0
    return {"particles": int(m.n_particles), "rate": m.n_particles * n / wall, "arch": live}


def celebi_rate(arch: str) -> dict:
    """Our forward throughput on 8,192 particles with the full sand model and the blade pushing through."""
    from celebi.sim import Simulator

    scene = _scene(soil=BLOCK, tool={"position": [0.03, 0.06, 0.06]}, solver={"free_air_skip": False})
    with Simulator(scene, arch=arch) as sim:
        sim.run(_push_controls(5))
        u = _push_controls(40)
        sim.reset()
        t0 = time.perf_counter()
        sim.run(u)
        wall = time.perf_counter() - t0
        return {
            "particles": sim.n_particles,
            "rate": sim.n_particles * len(u) * sim.scene.time.substeps / wall,
            "arch": sim.runtime.arch,
        }


def gradient_cost(arch: str, repeats: int = 7, tape_memory_mb: float | None = None) -> dict:
    """(recorded forward + backward) / plain forward on the 8,192-particle push (10 steps); each repeat
    times a plain forward and then a gradient back to back, and the median ratio is reported (the
    machine may be shared: short interleaved repeats see the same conditions). The same ratio of
    process CPU time (all threads) is reported too: it measures the work, which other processes on a
    shared machine disturb far less than the wall time. ``tape_memory_mb``: `SolverConfig.tape_memory_mb`
    (None: the default scene's)."""
    from celebi.sim import Simulator

    solver = {"free_air_skip": False}
    if tape_memory_mb is not None:
        solver["tape_memory_mb"] = tape_memory_mb
    scene = _scene(soil=BLOCK, tool={"position": [0.03, 0.06, 0.06]}, solver=solver)
    runs = []
    with Simulator(scene, arch=arch) as sim:
        u = _push_controls(GRADIENT_STEPS)
        sim.run(u[:2], requires_grad=True)
        sim.backward(np.ones((sim.n_particles, 3)))  # compile
        for _ in range(repeats):
            sim.reset()
            t0, c0 = time.perf_counter(), time.process_time()
            sim.run(u)
            t_plain, c_plain = time.perf_counter() - t0, time.process_time() - c0
            sim.reset()
            t0, c0 = time.perf_counter(), time.process_time()
            sim.run(u, requires_grad=True)
            sim.backward(np.ones((sim.n_particles, 3)))
            t_grad, c_grad = time.perf_counter() - t0, time.process_time() - c0
            runs.append(
                {
                    "forward_s": t_plain,
                    "recorded_s": sim.stats.wall_s,
                    "backward_s": t_grad - sim.stats.wall_s,
                    "ratio": t_grad / t_plain,
                    "cpu_ratio": c_grad / c_plain,
                }
            )
        window, memory = sim.k.window, sim.memory_bytes()
        kept, budget = sim.stats.taped_steps, sim.scene.solver.tape_memory_mb
    median = sorted(runs, key=lambda r: r["ratio"])[len(runs) // 2]
    cpu = sorted(r["cpu_ratio"] for r in runs)
    return {
        **median,
        "ratios": [r["ratio"] for r in runs],
        "cpu_ratios": [r["cpu_ratio"] for r in runs],
        "cpu_ratio": cpu[len(cpu) // 2],
        "window": window,
        "substeps": scene.time.substeps,
        "steps": GRADIENT_STEPS,
        "kept_steps": kept,
        "tape_memory_mb": budget,
        "fields": memory["fields"],
        "tape": memory["tape"],
    }


def gradient_memory(arch: str, steps: int, substeps: int) -> dict:
    """Peak memory of one full-horizon gradient: simulator storage and the process's peak RSS."""
    from celebi.sim import Simulator

    overrides = {
        "time": {"substeps": substeps},
        "solver": {"free_air_skip": False, "tape_memory_mb": 0.0},  # the memory-lean path
        "tool": {"position": [0.03, 0.06, 0.06]},
        "material": {"youngs_modulus": 3e4},  # soft enough to stay stable at 10 substeps
    }
    scene = _scene(**overrides)
    with Simulator(scene, arch=arch) as sim:
        base_rss = _peak_rss_bytes()
        sim.run(_push_controls(steps, speed=0.02), requires_grad=True)
        sim.backward(np.ones((sim.n_particles, 3)))
        mem = sim.memory_bytes()
        return {
            "steps": steps,
            "substeps": substeps,
            "window": sim.k.window,
            "particles": sim.n_particles,
            "fields": mem["fields"],
            "checkpoints": mem["checkpoints"],
            "rss_before": base_rss,
            "rss_peak": _peak_rss_bytes(),
        }


def _straight(delta, speed: float = 0.1, dt: float = 0.01) -> np.ndarray:
    """Controls of a straight translation ``delta`` (m) at ``speed``."""
    delta = np.asarray(delta, float)
    steps = max(1, int(round(np.linalg.norm(delta) / (speed * dt))))
    return np.tile(np.concatenate([delta / steps, np.zeros(3)]), (steps, 1))


CONFIGS = {  # free-air / sleeping configurations of the whole-excavation case
    "full": {"free_air_skip": False},
    "skip": {"free_air_skip": True},
    "sleep": {"free_air_skip": True, "sleep": True},
}


def _differences(x: np.ndarray, reference: np.ndarray, scene) -> dict:
    """How far the final particles ``x`` are from ``reference``: the soil surface (`SoilSurface`,
    the yardstick every loss is read on) on average and at most, and the particles."""
    from celebi.perception import SoilSurface

    surface = SoilSurface.of_scene(scene)
    h, h_ref = surface.heights(x), surface.heights(reference)
    return {
        "surface_diff": float(np.mean(np.abs(h - h_ref))),
        "surface_diff_max": float(np.max(np.abs(h - h_ref))),
        "max_displacement_diff": float(np.abs(x - reference).max()),
    }


def whole_excavation() -> tuple:
    """The whole excavation (Θ = 0) of the default skill as the robot would run it: the start pose
    6 cm above the skill's start, and the controls of the approach, the skill, the lift and the
    return (a dict of phases)."""
    from celebi.geometry import Pose
    from celebi.skills import default_skill_config, make_skill

    skill = make_skill(default_skill_config("excavate"))
    theta = np.zeros(skill.n_params)
    start = skill.plan(theta).start
    end = np.array(skill.waypoints(theta).poses[-1].position)
    park = np.array(start.position) + [0.0, 0.0, 0.06]
    phases = {
        "approach": _straight(np.array(start.position) - park),
        "skill": skill.controls(theta).controls,
        "lift": _straight([0.0, 0.0, park[2] - end[2]]),
        "return": _straight([park[0] - end[0], park[1] - end[1], 0.0]),
    }
    return Pose(tuple(park), start.rotvec), phases


def free_air_saving(arch: str) -> dict:
    """A whole excavation (Θ = 0) on the default scene — approach from 6 cm above the start, the
    skill, lift and return — with every step simulated, with free-air skipping, and with sleeping
    particles as well (`CONFIGS`); which phase's steps were skipped, how many particle-steps were
    simulated, how many particles were still moving faster than the rest speed when each phase
    ended, and how far the final surface is from the full simulation's — beside how far two runs of
    the full simulation are from each other (parallel float32 sums in a varying order: the floor)."""
    from celebi.sim import Simulator

    start, phases = whole_excavation()
    controls = np.vstack(list(phases.values()))
    out = {"steps": len(controls), "phases": {}}
    sims = {name: Simulator(_scene(solver=solver), arch=arch) for name, solver in CONFIGS.items()}
    try:
        for sim in sims.values():  # compile
            sim.reset(tool_pose=start)
            sim.run(controls[:2], requires_grad=True)
            sim.backward(np.ones((sim.n_particles, 3)))
        forward = {name: [] for name in sims}
        gradient = {name: [] for name in sims}
        finals = {name: [] for name in sims}
        for _ in range(3):  # runs alternate, so every configuration sees the same machine
            for name, sim in sims.items():
                sim.reset(tool_pose=start)
                t0 = time.perf_counter()
                finals[name].append(sim.run(controls).x)
                forward[name].append(time.perf_counter() - t0)
        for _ in range(2):
            for name, sim in sims.items():
                sim.reset(tool_pose=start)
                t0 = time.perf_counter()
                sim.run(controls, requires_grad=True)
                sim.backward(np.ones((sim.n_particles, 3)))
                gradient[name].append(time.perf_counter() - t0)
        scene = sims["full"].scene
        reference = finals["full"][-1]
        out["run_to_run"] = _differences(finals["full"][0], reference, scene)
        for name, sim in sims.items():
            out[name] = {
                "forward_s": float(np.median(forward[name])),
                "gradient_s": float(np.mean(gradient[name])),
                "skipped": sim.stats.skipped_steps,
                "particle_steps": sim.stats.awake_particle_steps,
                "checkpoints": sim.stats.checkpoint_bytes,
                **_differences(finals[name][-1], reference, scene),
            }
        out["particles"] = sims["full"].n_particles
        rest = sims["skip"].scene.solver.rest_speed
        for name in ("skip", "sleep"):
            sim = sims[name]
            sim.reset(tool_pose=start)
            for phase, u in phases.items():
                speed = np.linalg.norm(sim.run(u).v, axis=1)
                row = out["phases"].setdefault(phase, {"steps": len(u)})
                row[name] = {
                    "skipped": sim.stats.skipped_steps,
                    "particle_steps": sim.stats.awake_particle_steps,
                    "moving_at_end": int(np.sum(speed > rest)),
                }
        out["rest_speed"] = rest
        # the sensitivity floor: the same dig from soil sampled up to 1 µm away (settled anew)
        sim = sims["full"]
        jitter = np.random.default_rng(0).uniform(-1e-6, 1e-6, (sim.n_particles, 3))
        sim.reset(particles=sim.initial_particles + jitter, tool_pose=start)
        out["perturbed"] = _differences(sim.run(controls).x, reference, scene)
    finally:
        for sim in sims.values():
            sim.close()
    return out


def _compile_paper_kernels(arch: str) -> None:
    """Compile the paper-scale scene's kernels into Taichi's offline cache (one short gradient), so
    that the measuring process's peak memory is the simulation's, not the compiler's."""
    from celebi.sim import Simulator, load_scene
    from celebi.sim.config import SCENES_DIR

    with Simulator(load_scene(SCENES_DIR / "paper.toml"), arch=arch) as sim:
        sim.run(np.zeros((1, 6)), requires_grad=True)
        sim.backward(np.ones((sim.n_particles, 3)))


def paper_scale_gradient(arch: str) -> dict:
    """The paper-scale scene: ~27k particles, 300 steps × 20 substeps, one full-horizon gradient,
    memory-lean (no tape: at this scale a step takes ~130 MB of it, so the default 1 GB would keep 8 of
    300 steps and only add memory)."""
    from celebi.sim import Simulator, load_scene
    from celebi.sim.config import SCENES_DIR, with_overrides

    scene = with_overrides(load_scene(SCENES_DIR / "paper.toml"), solver={"tape_memory_mb": 0.0})
    v = 0.05 * scene.time.dt  # 5 cm/s
    u = np.zeros((300, 6))
    u[:60, 2] = -v  # approach: the tip comes down 3 cm to the surface (free air)
    u[60:100, 2] = -v  # insert 2 cm
    u[100:220, 0] = v  # push 6 cm
    u[220:300, 2] = v  # lift 4 cm
    with Simulator(scene, arch=arch) as sim:
        base_rss = _peak_rss_bytes()
        t0 = time.perf_counter()
        sim.run(u, requires_grad=True)
        t_fwd = time.perf_counter() - t0
        grads = sim.backward(np.ones((sim.n_particles, 3)))
        wall = time.perf_counter() - t0
        mem = sim.memory_bytes()
        return {
            "particles": sim.n_particles,
            "steps": 300,
            "simulated": sim.stats.simulated_steps,
            "forward_s": t_fwd,
            "gradient_s": wall,
            "fields": mem["fields"],
            "checkpoints": mem["checkpoints"],
            "rss_before": base_rss,
            "rss_peak": _peak_rss_bytes(),
            "finite": bool(np.all(np.isfinite(grads.controls))),
            "arch": sim.runtime.arch,
        }


# ---------------------------------------------------------------------- report


def _mb(b: float) -> str:
    return f"{b / 2**20:.1f} MB"


def run_benchmarks(
    arch: str = "auto",
    doc: Path = Path("docs/benchmarks.md"),
    paper_scale: bool = True,
    console: Console | None = None,
) -> dict:
    """Run every simulator benchmark, print a table, and write the "sim" section of ``doc``."""
    console = console or Console()
    results: dict = {}
    with console.status("Taichi mpm3d example ..."):
        results["mpm3d"] = _in_child(mpm3d_rate, arch)
    with console.status("celebi forward throughput ..."):
        results["celebi"] = _in_child(celebi_rate, arch)
    with console.status("gradient cost ..."):
        results["grad"] = _in_child(gradient_cost, arch)
    with console.status("gradient cost, memory-lean (no tape) ..."):
        results["grad_lean"] = _in_child(gradient_cost, arch, 7, 0.0)
    results["memory_steps"] = []
    for steps in (50, 100, 200):
        with console.status(f"memory, {steps} steps ..."):
            results["memory_steps"].append(_in_child(gradient_memory, arch, steps, 20))
    results["memory_substeps"] = []
    for substeps in (10, 20, 40):
        with console.status(f"memory, {substeps} substeps ..."):
            results["memory_substeps"].append(_in_child(gradient_memory, arch, 50, substeps))
    with console.status("free-air saving on a whole excavation skill ..."):
        results["free_air"] = _in_child(free_air_saving, arch)
    if paper_scale:
        with console.status("paper-scale gradient (27k particles, 300 steps × 20 substeps) ..."):
            _in_child(_compile_paper_kernels, arch)
            results["paper"] = _in_child(paper_scale_gradient, arch)
    markdown = render(results)
    console.print(markdown)
    update_benchmarks_doc("sim", markdown, doc)
    console.print(f"written to {doc}")
    return results


def render(r: dict) -> str:
    m3, ours, g, gl = r["mpm3d"], r["celebi"], r["grad"], r["grad_lean"]
    lines = [
        "## Simulator (`celebi sim bench`)",
        "",
        f"Backend: {ours['arch']}. Each figure comes from a fresh process of the same run.",
        "",
        "| figure | value | target |",
        "|---|---|---|",
        f"| Taichi `mpm3d` example, {m3['particles']} particles | "
        f"{m3['rate'] / 1e6:.2f} M particle-substeps/s | |",
        f"| Celebi, full sand model + tool pushing, {ours['particles']} particles | "
        f"{ours['rate'] / 1e6:.2f} M particle-substeps/s | |",
        f"| **throughput ratio Celebi / mpm3d** | **{ours['rate'] / m3['rate']:.2f}** | ≥ 0.8 (issue 9) |",
        f"| gradient cost (recorded forward {g['recorded_s']:.2f} s + backward {g['backward_s']:.2f} s) / "
        f"forward {g['forward_s']:.2f} s, {g['steps']} steps of {g['substeps']} substeps, default solver "
        f"(tape ≤ {g['tape_memory_mb']:.0f} MB: {g['kept_steps']} steps kept, {_mb(g['tape'])}; fields "
        f"{_mb(g['fields'])}); median of {', '.join(f'{x:.2f}' for x in g['ratios'])} | "
        f"**{g['ratio']:.2f}** | ≤ 3 |",
        f"| the same in process CPU time (all threads; less disturbed by other load); median of "
        f"{', '.join(f'{x:.2f}' for x in g['cpu_ratios'])} | **{g['cpu_ratio']:.2f}** | ≤ 3 |",
        f"| the same memory-lean (`solver.tape_memory_mb = 0`: every step replayed, replay window "
        f"{gl['window']}; no tape); median of {', '.join(f'{x:.2f}' for x in gl['ratios'])}; in CPU time "
        f"{gl['cpu_ratio']:.2f} | **{gl['ratio']:.2f}** | |",
        "",
        "Peak memory of one full-horizon gradient, memory-lean (`tape_memory_mb = 0`; the default tape "
        "adds at most its budget), default scene with E = 30 kPa so that 10 substeps are stable, blade "
        "in the soil, no free-air skipping:",
        "",
        "| steps | substeps | particles | simulator storage | of which checkpoints | process peak RSS "
        "(before the run) |",
        "|---|---|---|---|---|---|",
    ]
    for row in r["memory_steps"] + r["memory_substeps"]:
        lines.append(
            f"| {row['steps']} | {row['substeps']} | {row['particles']} | "
            f"{_mb(row['fields'] + row['checkpoints'])} | "
            f"{_mb(row['checkpoints'])} | {_mb(row['rss_peak'])} ({_mb(row['rss_before'])}) |"
        )
    s = r["memory_steps"]
    per_step = (
        (s[-1]["checkpoints"] - s[0]["checkpoints"]) / (s[-1]["steps"] - s[0]["steps"]) / s[0]["particles"]
    )
    sub = r["memory_substeps"]
    lines += [
        "",
        f"Bytes per particle per stored step: {per_step:.0f} (25 numbers: x, v, C, F, Jp). Storage grows "
        f"linearly with steps; from 10 to 40 substeps it changes by "
        f"{(sub[-1]['fields'] + sub[-1]['checkpoints']) / (sub[0]['fields'] + sub[0]['checkpoints']):.2f}× "
        f"(replay windows {' / '.join(str(row['window']) for row in sub)} substeps: storage grows with the "
        "substep count only up to the window; beyond it only the saved window starts, 25 numbers per "
        "particle per window, are added).",
        "",
    ]
    fa = r["free_air"]
    full, n = fa["full"], fa["particles"]
    labels = {"full": "every step simulated", "skip": "free-air steps skipped",
              "sleep": "free-air steps skipped + sleeping particles"}
    lines += [
        f"Free-air motion on a whole excavation (Θ = 0: approach from 6 cm above the start, the skill, "
        f"lift and return; {fa['steps']} steps, default scene, {n} particles, settled soil; the runs of "
        "the three configurations alternate; surface: the soil surface (SoilSurface, 5 mm cells), against "
        "the last run with every step simulated; the next row is the first such run against it, the "
        "run-to-run floor of parallel float32 sums; the last row is the same dig from soil sampled up to "
        "1 µm away, how much a dig this long amplifies a tiny change: differences of that size are not "
        "the method's):",
        "",
        "| | forward (median of 3) | forward + backward (mean of 2) | steps skipped | particle-steps "
        "simulated | checkpoints | final surface: mean (largest) difference | largest particle "
        "displacement difference |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, label in labels.items():
        c = fa[name]
        lines.append(
            f"| {label} | {c['forward_s']:.1f} s ({full['forward_s'] / c['forward_s']:.2f}×) | "
            f"{c['gradient_s']:.1f} s ({full['gradient_s'] / c['gradient_s']:.2f}×) | {c['skipped']} | "
            f"{c['particle_steps'] / (n * fa['steps']):.0%} | {_mb(c['checkpoints'])} | "
            f"{c['surface_diff'] * 1e3:.2f} ({c['surface_diff_max'] * 1e3:.1f}) mm | "
            f"{c['max_displacement_diff'] * 1e3:.2f} mm |"
        )
    floor = fa["run_to_run"]
    lines.append(
        f"| every step simulated, run to run | | | | | | {floor['surface_diff'] * 1e3:.2f} "
        f"({floor['surface_diff_max'] * 1e3:.1f}) mm | {floor['max_displacement_diff'] * 1e3:.2f} mm |"
    )
    jit = fa["perturbed"]
    lines.append(
        f"| every step simulated, soil sampled up to 1 µm away | | | | | | {jit['surface_diff'] * 1e3:.2f} "
        f"({jit['surface_diff_max'] * 1e3:.1f}) mm | {jit['max_displacement_diff'] * 1e3:.2f} mm |"
    )
    lines += [
        "",
        f"| phase | steps | skipped (free air) | skipped (sleeping) | particle-steps simulated (sleeping) | "
        f"particles faster than {fa['rest_speed'] * 100:g} cm/s at its end |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {name} | {ph['steps']} | {ph['skip']['skipped']} | {ph['sleep']['skipped']} | "
        f"{ph['sleep']['particle_steps'] / (n * ph['steps']):.0%} | {ph['skip']['moving_at_end']} |"
        for name, ph in fa["phases"].items()
    ]
    lines += [
        "",
        "A step is skipped when the tool is far from the soil and the soil is at rest (settled soil is "
        "an equilibrium; the surface difference above is what skipping costs on this dig). The "
        "lift begins with soil on the blade, "
        "and the soil it left keeps settling through the return, so those steps are simulated until it "
        "rests. With sleeping particles (`solver.sleep`), soil that stayed at rest through a simulated "
        "step away from the tool and from moving soil is frozen: only the disturbed soil is simulated, "
        "and a step in which every particle sleeps is skipped.",
        "",
    ]
    if "paper" in r:
        p = r["paper"]
        lines += [
            f"Paper-scale gradient ({p['particles']} particles, {p['steps']} steps × 20 substeps, "
            f"{p['simulated']} simulated, backend {p['arch']}): forward {p['forward_s']:.0f} s, "
            f"forward + backward {p['gradient_s']:.0f} s, memory-lean (`tape_memory_mb = 0`); "
            f"simulator storage "
            f"{_mb(p['fields'] + p['checkpoints'])} (checkpoints {_mb(p['checkpoints'])}); process peak RSS "
            f"{_mb(p['rss_peak'])}, of which {_mb(p['rss_before'])} before the run (Python, Taichi, fields). "
            f"Target: under 1 GB. Gradients finite: {p['finite']}.",
            "",
        ]
    return "\n".join(lines)


@exit_codes()
def bench_sim_command(
    arch: Annotated[
        str, typer.Option(help="Taichi backend: auto (CUDA if present, else CPU), cpu or cuda.")
    ] = "auto",
    doc: Annotated[Path, typer.Option(help="Markdown file that receives the figures.")] = Path(
        "docs/benchmarks.md"
    ),
    paper_scale: Annotated[
        bool, typer.Option(help="Also measure the paper-scale gradient (slow on a CPU).")
    ] = True,
    batch: Annotated[
        bool, typer.Option(help="Only the batch benchmark (environments per simulator; its own block).")
    ] = False,
    sizes: Annotated[str | None, typer.Option(
        help="Batch sizes of --batch, comma-separated (default: every layout the rollouts may choose, "
             "celebi.tasks.rollout.BATCH_SIZES).")] = None,
    scenes: Annotated[
        str, typer.Option(help="Scenes of --batch: default, or profile names.")
    ] = "cpu,default",
) -> None:
    """Throughput against Taichi's mpm3d example, gradient cost, memory, free-air saving, paper scale;
    with --batch, throughput and memory of batches of environments against one.

    Printed, and written into the "sim" (or "batch") section of --doc."""
    if batch:
        from celebi.sim_batch_bench import SIZES, run_batch_benchmark

        run_batch_benchmark(tuple(s.strip() for s in scenes.split(",")),
                            SIZES if sizes is None else parse_sizes(sizes), arch=arch, doc=doc)
        return
    run_benchmarks(arch=arch, doc=doc, paper_scale=paper_scale)


def parse_sizes(text: str) -> tuple[int, ...]:
    """``"1,2,4"`` → (1, 2, 4); a clear error naming --sizes otherwise."""
    try:
        sizes = tuple(int(s) for s in text.split(","))
    except ValueError:
        sizes = ()
    if not sizes or min(sizes) < 1:
        raise ConfigError(f"--sizes must be comma-separated integers >= 1, got {text!r}")
    return sizes
