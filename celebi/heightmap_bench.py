"""`celebi perception bench`: the height-map yardstick's noise floors, by resolution, with their cost.

For each resolution (1, 2, 4, 8 and 16 particles per 10 mm cell of the default scene, and the
CPU experiment profile) the same flat soil is sampled ``samplings`` ways (the simulator's own
jittered lattice, other seeds; nothing else changes), settled, and put through the same skill
(excavate-1's skill at Θ = 0.1, the profile's own skill on the CPU profile). Each state is read
with `SoilSurface` (the yardstick) and with the particle-tops estimator it replaced
(`celebi.perception.particle_tops`, the tasks' old settings), and the report gives:

- the floor of one reading: the largest mean |Δh| between two of the first three samplings,
  settled flat soil and after the dig (what `celebi.perception.floor.single_reading_floor` reads);
- the floor of the mean of K readings, K = 2 and 4: mean |Δh| between the means of two disjoint
  sets of K samplings, and the K the decision floor (0.35 mm) needs at that resolution, from
  `mean_floor` of all the samplings;
- the cost of one rollout (wall time of the skill's forward simulation, median) and so of a
  reading at the decision floor.

Free-air skipping's own error is measured on the same yardstick: the whole excavation of the
simulator benchmark (approach from 6 cm above, skill, lift, return) at the default scene, with
and without skipping, from the same sampling, beside the floor.

The measurements go to ``celebi/perception/floors.json`` (the data every floor printed beside a
number comes from), a table into docs/benchmarks.md and a plot into docs/figures; ``--from-json``
re-renders both from the data alone. `celebi.cli`'s ``GROUP_COMMANDS`` makes
`bench_heightmap_command` ``celebi perception bench``.
"""

from __future__ import annotations

import json
import platform
import tempfile
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from tqdm.auto import tqdm

from celebi.errors import exit_codes
from celebi.perception.floor import DECISION_FLOOR_M, FLOORS_FILE, mean_floor, pairwise_distance

DENSITIES = (1, 2, 4, 8, 16)
THETA = 0.1


def _resolutions(include_cpu_profile: bool) -> list[dict]:
    rows = [{"label": f"{ppc} per cell", "particles_per_cell": ppc, "dx_m": 0.01, "profile": None}
            for ppc in DENSITIES]
    if include_cpu_profile:
        rows.append({"label": "CPU profile (2 per cell, dx 12.5 mm)", "particles_per_cell": 2, "dx_m": 0.0125,
                     "profile": "cpu"})
    return rows


def _scene_and_skill(row: dict, workdir: Path):
    """The scene and excavation skill a resolution is measured on."""
    from celebi.cell import load_cell
    from celebi.sim import load_scene, with_overrides
    from celebi.sim.config import SCENES_DIR
    from celebi.skills import default_skill_config, load_skill_config, make_skill

    if row["profile"] is None:
        scene = with_overrides(load_scene(SCENES_DIR / "default.toml"), grid={"dx": row["dx_m"]},
                               soil={"particles_per_cell": row["particles_per_cell"]})
        config = default_skill_config("excavate")
    else:
        from celebi.tasks.profiles import load_profile

        scene_path, skills = load_profile(row["profile"]).write_configs(workdir)
        scene = load_scene(scene_path)
        config = default_skill_config("excavate") if skills["excavate"] is None else load_skill_config(
            skills["excavate"])
    return scene, make_skill(config, load_cell(scene.cell))


def _readers(scene):
    from celebi.perception import SoilSurface, default_grid
    from celebi.perception.particle_tops import ParticleTopsHeightMap

    grid = default_grid(tuple(scene.container.size[:2]))
    s = scene.lattice_spacing
    return {"surface": SoilSurface.of_scene(scene, grid),
            "particle_tops": ParticleTopsHeightMap(grid, footprint_m=0.008, tau_m=0.001,
                                                   surface_offset_m=s / 2)}


def _floors(maps: np.ndarray) -> dict:
    """Single-reading distance (first three), K = 2 and 4 means (disjoint halves), K needed."""
    out = {"distance_m": pairwise_distance(maps[:3])}
    for k in (2, 4):
        if 2 * k <= len(maps):
            out[f"mean_of_{k}_m"] = float(np.abs(maps[:k].mean(0) - maps[k:2 * k].mean(0)).mean())
    # mean_floor of all n samplings is the floor of their mean: scale it to K ∝ 1/√K
    n, f_n = len(maps), mean_floor(maps)
    out["k_for_decision_floor"] = int(np.ceil(n * (f_n / DECISION_FLOOR_M) ** 2))
    return out


def measure_resolution(row: dict, samplings: int, arch: str = "cpu") -> dict:
    """Floors and costs of one resolution (see the module docstring)."""
    from celebi.sim import Simulator
    from celebi.sim.sampling import sample_box

    with tempfile.TemporaryDirectory() as tmp:
        scene, skill = _scene_and_skill(row, Path(tmp))
    soil, readers = scene.soil, _readers(scene)
    plan = skill.plan(np.full(skill.n_params, THETA))
    controls = plan.controls().controls
    sim = None
    maps = {name: {"flat": [], "dug": []} for name in readers}
    times, cpu = [], []
    try:
        for seed in tqdm(range(samplings), desc=row["label"], unit="sampling", leave=False):
            x0, volume = sample_box(soil.box_min, soil.box_max, scene.lattice_spacing, soil.jitter, seed)
            if sim is None:
                sim = Simulator(scene, particles=x0, particle_volume=volume, arch=arch)
            sim.reset(particles=x0, tool_pose=plan.start)
            flat = sim.particles()
            t0, c0 = time.perf_counter(), time.process_time()
            dug = np.asarray(sim.run(controls).x, dtype=np.float64)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            for name, reader in readers.items():
                maps[name]["flat"].append(reader.heights(flat))
                maps[name]["dug"].append(reader.heights(dug))
        n = sim.n_particles
    finally:
        if sim is not None:
            sim.close()
    result = {**row, "spacing_m": scene.lattice_spacing, "particles": n, "samplings": samplings,
              "rollout_s": float(np.median(times)), "rollout_cpu_s": float(np.median(cpu)),
              "steps": int(len(controls))}
    for name in readers:
        result[name] = {state: _floors(np.stack(v)) for state, v in maps[name].items()}
    return result


def free_air_error(samplings: int = 2, arch: str = "cpu") -> dict:
    """The whole excavation with and without free-air skipping, read with `SoilSurface`, from the
    same samplings of the default scene; and two full runs of one sampling (the run-to-run floor
    of parallel float32 sums)."""
    from celebi.sim import Simulator, load_scene, with_overrides
    from celebi.sim.sampling import sample_box
    from celebi.sim_bench import whole_excavation

    base = load_scene()
    reader = _readers(base)["surface"]
    start, phases = whole_excavation()
    controls = np.vstack(list(phases.values()))
    sims = {flag: Simulator(with_overrides(base, solver={"free_air_skip": flag}), arch=arch)
            for flag in (False, True)}
    diffs, skipped, run_to_run = [], [], None
    try:
        for seed in range(samplings):
            soil = base.soil
            x0, _ = sample_box(soil.box_min, soil.box_max, base.lattice_spacing, soil.jitter, seed)
            h = {}
            for flag, sim in sims.items():
                sim.reset(particles=x0, tool_pose=start)
                h[flag] = reader.heights(sim.run(controls).x)
                if flag:
                    skipped.append(sim.stats.skipped_steps)
            diffs.append(float(np.abs(h[True] - h[False]).mean()))
            if run_to_run is None:
                sims[False].reset(particles=x0, tool_pose=start)
                run_to_run = float(np.abs(reader.heights(sims[False].run(controls).x) - h[False]).mean())
    finally:
        for sim in sims.values():
            sim.close()
    return {"steps": int(len(controls)), "skipped_steps": int(np.median(skipped)), "samplings": samplings,
            "mean_difference_m": diffs, "run_to_run_m": run_to_run}


def run_heightmap_bench(samplings: int = 8, include_cpu_profile: bool = True, arch: str = "cpu",
                        data_file: Path = FLOORS_FILE, resume: bool = False) -> dict:
    """Measure every resolution and free-air skipping, writing ``data_file`` after each (with
    ``resume``, what it already holds for these settings is kept, not measured again)."""
    data = {"machine": f"{platform.machine()}, Python {platform.python_version()}", "theta": THETA,
            "decision_floor_m": DECISION_FLOOR_M, "samplings": samplings, "resolutions": []}
    if resume and Path(data_file).is_file():
        old = json.loads(Path(data_file).read_text())
        if old.get("samplings") == samplings and old.get("theta") == THETA:
            data = old
    done = {r["label"] for r in data["resolutions"]}
    for row in _resolutions(include_cpu_profile):
        if row["label"] not in done:
            data["resolutions"].append(measure_resolution(row, samplings, arch))
            Path(data_file).write_text(json.dumps(data, indent=1) + "\n")
    if "free_air" not in data:
        data["free_air"] = free_air_error(arch=arch)
        Path(data_file).write_text(json.dumps(data, indent=1) + "\n")
    return data


def _mm(v) -> str:
    return "—" if v is None else f"{v * 1e3:.2f}"


def render(data: dict) -> str:
    """The markdown block of the benchmarks document, from the measured data."""
    lines = [
        "## Height-map yardstick (`celebi perception bench`)",
        "",
        f"{data['machine']}. The same flat soil of the default scene sampled "
        f"{data['resolutions'][0]['samplings']} ways (the simulator's jittered lattice, other seeds), "
        f"settled (**flat**), then dug by excavate-1's skill at Θ = {data['theta']} (**dug**; the CPU "
        "profile: its own faster skill). Floor of one reading: the largest mean |Δh| between two of "
        "three samplings; of a mean of K: mean |Δh| between two disjoint means of K. Surface: "
        "`SoilSurface`, the yardstick; tops: the particle-tops estimator it replaced (8 mm footprint, "
        "τ = 1 mm). Data: `celebi/perception/floors.json`; "
        "`celebi perception bench --from-json` re-renders this block and the figure.",
        "",
        "| resolution | spacing | particles | flat: surface / tops (mm) | dug: surface / tops (mm) | "
        "dug, mean of 2 / of 4 (mm) | K for ≤ 0.35 mm after the dig | one rollout (wall / CPU) | "
        "a reading at ≤ 0.35 mm |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in data["resolutions"]:
        s, t = r["surface"], r["particle_tops"]
        k = s["dug"]["k_for_decision_floor"]
        lines.append(
            f"| {r['label']} | {r['spacing_m'] * 1e3:.1f} mm | {r['particles']:,} | "
            f"{_mm(s['flat']['distance_m'])} / {_mm(t['flat']['distance_m'])} | "
            f"**{_mm(s['dug']['distance_m'])}** / {_mm(t['dug']['distance_m'])} | "
            f"{_mm(s['dug'].get('mean_of_2_m'))} / {_mm(s['dug'].get('mean_of_4_m'))} | {k} | "
            f"{r['rollout_s']:.1f} s / {r['rollout_cpu_s']:.1f} s | {k * r['rollout_cpu_s']:.0f} s CPU |")
    fa = data["free_air"]
    diffs = ", ".join(_mm(d) for d in fa["mean_difference_m"])
    lines += [
        "",
        "Free-air skipping on the same yardstick (default scene, the simulator benchmark's whole excavation: "
        f"{fa['steps']} steps, {fa['skipped_steps']} skipped): mean |Δh| against every step simulated "
        f"{diffs} mm over {fa['samplings']} samplings; two full runs of one sampling differ by "
        f"{_mm(fa['run_to_run_m'])} mm (parallel float32 sums). "
        f"Decision floor: {_mm(data['decision_floor_m'])} mm.",
    ]
    return "\n".join(lines)


def plot(data: dict, path: Path) -> Path:
    """Floor of one reading against particles per cell, surface and tops, flat and dug."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from celebi.report import save_figure

    rows = [r for r in data["resolutions"] if r["profile"] is None]
    ppc = [r["particles_per_cell"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for name, colour in (("surface", "tab:red"), ("particle_tops", "tab:gray")):
        for state, ls in (("flat", "--"), ("dug", "-")):
            ax.plot(ppc, [r[name][state]["distance_m"] * 1e3 for r in rows], ls, marker="o", color=colour,
                    label=f"{name.replace('_', ' ')}, {state}")
    ax.plot(ppc, [r["surface"]["dug"].get("mean_of_4_m", np.nan) * 1e3 for r in rows], ":", marker="s",
            color="tab:red", label="surface, dug, mean of 4")
    ax.axhline(data["decision_floor_m"] * 1e3, color="k", lw=0.8, label="decision floor")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("particles per 10 mm cell")
    ax.set_ylabel("mean |Δh| between samplings (mm)")
    ax.set_title("Height-map floors by resolution", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def bench_heightmap(doc: Path, from_json: bool = False, samplings: int = 8, include_cpu_profile: bool = True,
                    arch: str = "cpu", data_file: Path = FLOORS_FILE, resume: bool = False) -> dict:
    """Measure (unless ``from_json``), write the data, the benchmarks block and the figure."""
    from celebi.report import update_benchmarks_doc

    if from_json:
        data = json.loads(Path(data_file).read_text())
    else:
        data = run_heightmap_bench(samplings, include_cpu_profile, arch, data_file, resume)
    update_benchmarks_doc("heightmap", render(data), doc)
    plot(data, Path(doc).parent / "figures" / "heightmap_floors.png")
    return data


@exit_codes()
def bench_heightmap_command(
    doc: Annotated[Path, typer.Option(help="Markdown file that receives the table.")]
    = Path("docs/benchmarks.md"),
    samplings: Annotated[int, typer.Option(min=4, max=64, help="Samplings of the soil per resolution.")] = 8,
    cpu_profile: Annotated[bool, typer.Option(help="Also measure the CPU experiment profile.")] = True,
    from_json: Annotated[bool, typer.Option(help="Only re-render from celebi/perception/floors.json.")]
    = False,
    arch: Annotated[str, typer.Option(help="Taichi backend: cpu or cuda.")] = "cpu",
    resume: Annotated[bool, typer.Option(help="Keep what floors.json already holds for these settings.")]
    = False,
) -> None:
    """The height map's noise floors by resolution, flat and after a dig, with their cost.

    Surface against particle tops, the samplings a decision needs, their cost, and free-air skipping's
    error on that yardstick; written to celebi/perception/floors.json and the "heightmap" section of --doc."""
    data = bench_heightmap(doc, from_json=from_json, samplings=samplings, include_cpu_profile=cpu_profile,
                           arch=arch, resume=resume)
    typer.echo(render(data))
