"""`celebi perception definitions`: the surface definitions the yardstick was chosen among, measured.

A definition of the soil's surface from particles trades two errors: how far two samplings of the
same soil read apart (its *noise*), and how much of a narrow feature it fills in (its *dilation*).
This study measures both for each candidate, on soils built from the simulator's own sampling
(`celebi.sim.sampling.sample_box`, unsettled: the definitions differ in how they read particles,
not in physics), at 1, 2, 4, 8 and 16 particles per 10 mm cell:

- **flat noise**: the largest mean |Δh| between two of three samplings of a flat soil box;
- **flat bias**: the mean height read minus the box's top (a level other than ½ reads off it);
- **pit error**: a square pit two lattice spacings wide and 20 mm deep (`pit_soil`), read as the
  mean of eight samplings: how far the shallowest cell inside the pit reads above its bottom
  (the depth the definition fills in; the tests' limit is 1 mm).

The candidates are `SoilSurface` — the level set of the volume fraction, bare at kernel widths of 1,
1.25 and 1.5 spacings and at levels ½ and 0.3, and with its heights filtered by the edge-preserving
smoothing (`celebi.perception.smoothing`) over 5 and 8 mm at a relief of 1 mm and over 8 mm at
1.5 and 2 mm — and the particle-tops estimator it replaced (the highest centre in an 8 mm footprint
plus half a spacing). The data go to ``docs/data/surface_definitions.json``, a table into
docs/benchmarks.md and a figure into docs/figures; ``--from-json`` re-renders both.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from tqdm.auto import tqdm

from celebi.errors import exit_codes
from celebi.perception.floor import pairwise_distance
from celebi.perception.grid import HeightMapGrid, default_grid

DEPTH_M = 0.05
PIT_DEPTH_M = 0.02
DENSITIES = (1, 2, 4, 8, 16)
DATA_FILE = Path("docs/data/surface_definitions.json")
YARDSTICK = "surface, smoothed (8 mm, relief 1 mm): the yardstick"
#: label → (kind, SoilSurface's settings); kind "surface" is `SoilSurface`, "tops" the old estimator
DEFINITIONS: dict[str, tuple[str, dict]] = {
    YARDSTICK: ("surface", {}),
    "surface, smoothed (8 mm, relief 1.5 mm)": ("surface", {"relief_m": 0.0015}),
    "surface, smoothed (8 mm, relief 2 mm)": ("surface", {"relief_m": 0.002}),
    "surface, smoothed (5 mm, relief 1 mm)": ("surface", {"smoothing_m": 0.005}),
    "level set (h 1, level ½), not smoothed": ("surface", {"smoothing_m": 0.0}),
    "level set (h 1, level 0.3)": ("surface", {"smoothing_m": 0.0, "level": 0.3}),
    "level set (h 1.25, level ½)": ("surface", {"smoothing_m": 0.0, "kernel_spacings": 1.25}),
    "level set (h 1.5, level ½)": ("surface", {"smoothing_m": 0.0, "kernel_spacings": 1.5}),
    "particle tops (8 mm footprint)": ("tops", {}),
}


def spacing_m(ppc: int, dx_m: float = 0.01) -> float:
    """The lattice spacing of ``ppc`` particles per simulator cell of ``dx_m``."""
    return dx_m / ppc ** (1.0 / 3.0)


def container_m() -> tuple[float, float, float]:
    """The default cell's container footprint (x, y) and the soil's depth `DEPTH_M`."""
    from celebi.cell import load_cell

    x, y = load_cell().container.size[:2]
    return float(x), float(y), DEPTH_M


def flat_soil(ppc: int, seed: int, jitter: float = 0.5, top_m: float = DEPTH_M):
    """The simulator's own sampling of a flat soil box over the default container: (positions, volume)."""
    from celebi.sim.sampling import sample_box

    return sample_box((0.0, 0.0, 0.0), (*container_m()[:2], top_m), spacing_m(ppc), jitter, seed)


def pit_soil(ppc: int, seed: int, jitter: float = 0.5, grid: HeightMapGrid | None = None):
    """A square pit two lattice spacings wide, `PIT_DEPTH_M` deep to a lattice layer, in a flat soil:
    the particles of the 2 × 2 lattice columns around the container's centre above that layer are
    taken out. Returns particles, volume, the pit's bottom and the cells of ``grid`` inside the pit."""
    grid = grid if grid is not None else default_grid()
    s, size = spacing_m(ppc), np.array(container_m())
    x, volume = flat_soil(ppc, seed, jitter)
    sites, _ = flat_soil(ppc, seed, 0.0)                   # the same lattice, in the same order
    step = size / np.round(size / s)
    first = [int(np.floor(c / st - 0.5)) for c, st in zip(size[:2] / 2, step[:2], strict=True)]
    column = [np.floor(sites[:, a] / step[a]).astype(int) for a in range(2)]
    bottom = step[2] * round((DEPTH_M - PIT_DEPTH_M) / step[2])
    inside = (np.isin(column[0], [first[0], first[0] + 1]) & np.isin(column[1], [first[1], first[1] + 1])
              & (sites[:, 2] > bottom))
    xs, ys = grid.cell_centres()
    in_x = (xs > first[0] * step[0]) & (xs < (first[0] + 2) * step[0])
    in_y = (ys > first[1] * step[1]) & (ys < (first[1] + 2) * step[1])
    return x[~inside], volume, bottom, in_x[:, None] & in_y[None, :]


def reader(label: str, ppc: int, volume: float, grid: HeightMapGrid):
    """The height-map reader of definition ``label`` for soil of ``ppc`` particles per cell."""
    from celebi.perception.particle_tops import ParticleTopsHeightMap
    from celebi.perception.surface import SoilSurface

    kind, settings = DEFINITIONS[label]
    s = spacing_m(ppc)
    if kind == "tops":
        return ParticleTopsHeightMap(grid, footprint_m=0.008, tau_m=0.001, surface_offset_m=s / 2)
    return SoilSurface(grid, s, particle_volume_m3=volume, **settings)


def pit_grid(ppc: int) -> HeightMapGrid:
    """The map the pit is read on: 5 mm cells, or 2.5 mm where the pit is only two 5 mm cells wide
    (8 per cell and up), so that it is the surface that must keep the pit, not the map's grid."""
    return default_grid() if ppc < 8 else HeightMapGrid((0.0, 0.0), 0.0025, (96, 48))


def measure(ppc: int, samplings: int = 3, pit_samplings: int = 8) -> dict:
    """Every definition's flat noise, flat bias and pit error at ``ppc`` (the module docstring)."""
    grid, pgrid = default_grid(), pit_grid(ppc)
    flats = [flat_soil(ppc, seed) for seed in range(samplings)]
    pits = [pit_soil(ppc, seed, grid=pgrid) for seed in range(pit_samplings)]
    out = {"particles_per_cell": ppc, "spacing_m": spacing_m(ppc), "definitions": {}}
    for label in DEFINITIONS:
        maps = [reader(label, ppc, v, grid).heights(x) for x, v in flats]
        pit_maps = [reader(label, ppc, v, pgrid).heights(x)[cells] for x, v, _, cells in pits]
        bottom = pits[0][2]
        out["definitions"][label] = {
            "flat_noise_m": pairwise_distance(maps),
            "flat_bias_m": float(np.mean(maps) - DEPTH_M),
            "pit_error_m": float(np.mean(pit_maps, axis=0).min() - bottom),
        }
    return out


def run_study(samplings: int = 3, pit_samplings: int = 8) -> dict:
    """Every resolution of `DENSITIES` measured (`measure`), with the settings."""
    bar = tqdm(DENSITIES, desc="definitions", unit="resolution")
    rows = [measure(ppc, samplings, pit_samplings) for ppc in bar]
    return {"machine": f"{platform.machine()}, Python {platform.python_version()}", "samplings": samplings,
            "pit_samplings": pit_samplings, "pit_depth_m": PIT_DEPTH_M, "resolutions": rows}


def render(data: dict) -> str:
    """The markdown block of the benchmarks document, from the data."""
    labels = list(data["resolutions"][0]["definitions"])
    ppcs = [r["particles_per_cell"] for r in data["resolutions"]]
    head = " | ".join(f"{p} per cell" for p in ppcs)
    lines = [
        "## Surface definitions (`celebi perception definitions`)",
        "",
        f"{data['machine']}. Each definition of the surface read on soils of the simulator's own sampling "
        f"(unsettled) at 1–16 particles per 10 mm cell; each entry: **flat noise** (largest mean |Δh| "
        f"between two of {data['samplings']} samplings of a flat soil) / **pit error** (how far the "
        f"shallowest cell of a pit two spacings wide and {data['pit_depth_m'] * 1e3:.0f} mm deep reads above "
        f"its bottom, mean of {data['pit_samplings']} samplings; ≤ 1 mm keeps the pit) / flat bias, "
        "all in mm. "
        "Data: `docs/data/surface_definitions.json`; `celebi perception definitions --from-json` re-renders "
        "this block and the figure.",
        "",
        f"| definition | {head} |",
        "|---|" + "---|" * len(ppcs),
    ]
    for label in labels:
        cells = []
        for r in data["resolutions"]:
            d = r["definitions"][label]
            pit = f"{d['pit_error_m'] * 1e3:.1f}".replace("-0.0", "0.0")
            cells.append(f"{d['flat_noise_m'] * 1e3:.2f} / {pit} / {d['flat_bias_m'] * 1e3:+.2f}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(data: dict, path: Path) -> Path:
    """Flat noise against pit error, one marker per definition and resolution: the trade-off."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from celebi.report import save_figure

    fig, ax = plt.subplots(figsize=(6.8, 4.2))
    labels = list(data["resolutions"][0]["definitions"])
    for i, label in enumerate(labels):
        rows = data["resolutions"]
        noise = [r["definitions"][label]["flat_noise_m"] * 1e3 for r in rows]
        pit = [max(r["definitions"][label]["pit_error_m"] * 1e3, 0.05) for r in rows]
        ax.plot(pit, noise, "-o", color=f"C{i}", label=label, ms=4)
        for r, x, y in zip(rows, pit, noise, strict=True):
            ax.annotate(str(r["particles_per_cell"]), (x, y), fontsize=6, xytext=(2, 2),
                        textcoords="offset points")
    ax.axvline(1.0, color="k", lw=0.8, ls="--", label="pit kept (1 mm)")
    ax.set_xscale("log")
    ax.set_xlabel("pit two spacings wide: depth filled in (mm, log; ≤ 0.05 drawn at 0.05)")
    ax.set_ylabel("flat soil: mean |Δh| between samplings (mm)")
    ax.set_title("Surface definitions: noise against dilation (labels: particles per cell)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    return save_figure(fig, path)


@exit_codes()
def definitions_command(
    doc: Annotated[Path, typer.Option(help="Markdown file that receives the table.")]
    = Path("docs/benchmarks.md"),
    data_file: Annotated[Path, typer.Option(help="The study's data (JSON).")] = DATA_FILE,
    samplings: Annotated[int, typer.Option(min=3, max=32, help="Samplings of the flat soil.")] = 3,
    pit_samplings: Annotated[int, typer.Option(min=2, max=64, help="Samplings of the pit (their mean).")]
    = 8,
    from_json: Annotated[bool, typer.Option(help="Only re-render from --data-file.")] = False,
) -> None:
    """The surface definitions measured against each other: flat noise, pit depth kept, bias.

    Written to --data-file, the "surface-definitions" section of --doc and
    docs/figures/surface_definitions.png (beside --doc)."""
    from celebi.report import update_benchmarks_doc

    if from_json:
        data = json.loads(data_file.read_text())
    else:
        data = run_study(samplings, pit_samplings)
        data_file.parent.mkdir(parents=True, exist_ok=True)
        data_file.write_text(json.dumps(data, indent=1) + "\n")
    update_benchmarks_doc("surface-definitions", render(data), doc)
    plot(data, Path(doc).parent / "figures" / "surface_definitions.png")
    typer.echo(render(data))
