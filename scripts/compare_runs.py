"""How far the same runs made twice differ: every (task, method, seed) present in both folders, the
largest |Δ| of the evaluated final loss and of any epoch's training loss, and whether Θ was identical in
every epoch. A run made one thread per run at the same physics and optimiser repeats bit for bit; a run
made on Taichi's thread pool agrees only to rounding, which an optimiser amplifies (docs/optimisation.md
§4).

    .venv/bin/python scripts/compare_runs.py                  # the threaded rerun that §4 quotes
    .venv/bin/python scripts/compare_runs.py RUNS_A RUNS_B    # any two experiment folders' runs/

The default pair: the excavate-1 runs of docs/data/threaded-rerun-excavate-1 (made again on the thread
pool at f39aaa0, physics 4efde44a50dc, the generated tasks byte for byte the same) against the same runs
as first made, threaded too, and committed in docs/results/comparison-cpu-subset at 57845d4 (kept in its
reference/; the rest of that folder was replaced by the deterministic rerun).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).parents[1]
RERUN = ROOT / "docs" / "data" / "threaded-rerun-excavate-1" / "runs"
REFERENCE = ROOT / "docs" / "data" / "threaded-rerun-excavate-1" / "reference"


def pairs(a: Path, b: Path) -> dict[tuple[str, str], list[tuple[dict, dict]]]:
    """The finished runs of ``a`` (a runs/ folder: TASK/METHOD/seed-S.json) that ``b`` has finished too, by
    task and method."""
    found: dict[tuple[str, str], list[tuple[dict, dict]]] = {}
    for path in sorted(a.glob("*/*/seed-*.json")):
        other = b / path.relative_to(a)
        if other.is_file():
            x, y = json.loads(path.read_text()), json.loads(other.read_text())
            if x.get("complete") and y.get("complete"):
                found.setdefault((path.parts[-3], path.parts[-2]), []).append((x, y))
    return found


def table(a: Path, b: Path) -> str:
    lines = ["| task | method | runs | largest \\|Δ\\| of the evaluated final loss (mm) | "
             "largest \\|Δ\\| of a training epoch's loss (mm) | Θ identical in every epoch |",
             "|---|---|---|---|---|---|"]
    for (task, method), runs in pairs(a, b).items():
        final = [abs(x["evaluation"]["final"]["loss_m"] - y["evaluation"]["final"]["loss_m"])
                 for x, y in runs]
        epoch = [max(abs(p["loss_m"] - q["loss_m"]) for p, q in zip(x["records"], y["records"], strict=True))
                 for x, y in runs]
        same = all([p["theta"] for p in x["records"]] == [q["theta"] for q in y["records"]] for x, y in runs)
        lines.append(f"| {task} | {method} | {len(runs)} | {max(final) * 1e3:.3f} | {max(epoch) * 1e3:.3f} | "
                     f"{'yes' if same else 'no'} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="*", type=Path, help="two runs/ folders (default: the threaded rerun)")
    args = parser.parse_args()
    if len(args.runs) not in (0, 2):
        parser.error("give two runs/ folders, or none")
    a, b = args.runs or (RERUN, REFERENCE)
    print(table(a, b))


if __name__ == "__main__":
    main()
