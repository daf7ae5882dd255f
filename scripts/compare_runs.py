"""How far the same runs made twice differ: every (task, method, seed) present in both folders, the
largest |Δ| of the evaluated final loss and of any epoch's training loss, and whether Θ was identical in
every epoch. A run made one thread per run at the same physics and optimiser repeats bit for bit; a run
made on Taichi's thread pool agrees only to rounding, which an optimiser amplifies (docs/optimisation.md
§4).

    .venv/bin/python scripts/compare_runs.py                  # the threaded rerun that §4 quotes
    .venv/bin/python scripts/compare_runs.py RUNS_A RUNS_B    # any two experiment folders' runs/
    .venv/bin/python scripts/compare_runs.py --prefix LONG SHORT   # a longer budget's first epochs

With ``--prefix`` the runs of one folder may have more epochs than the other's (the same runs at a larger
budget, e.g. docs/results/comparison-cpu-20-epochs against the 10-epoch comparison): the epochs both
have are compared, and the evaluated final losses, of different Θ, are not.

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


def shared_records(x: dict, y: dict, prefix: bool) -> tuple[list[dict], list[dict]]:
    """The epochs of two runs to compare: all of them (the same number, else an error naming the run), or
    with ``prefix`` the ones both have."""
    p, q = x["records"], y["records"]
    if len(p) != len(q) and not prefix:
        run = f"{x['task']}/{x['method']}/seed-{x['seed']}"
        raise SystemExit(f"{run}: {len(p)} epochs against {len(q)}; --prefix compares the first ones")
    n = min(len(p), len(q))
    return p[:n], q[:n]


def largest(values) -> float:
    return max(values) * 1e3


def table(a: Path, b: Path, prefix: bool = False) -> str:
    lines = ["| task | method | runs | epochs compared | largest \\|Δ\\| of the evaluated final loss (mm) | "
             "largest \\|Δ\\| of a training epoch's loss (mm) | Θ identical in every epoch |",
             "|---|---|---|---|---|---|---|"]
    for (task, method), runs in pairs(a, b).items():
        shared = [shared_records(x, y, prefix) for x, y in runs]
        lengths = sorted({len(ps) for ps, _ in shared})
        whole = all(len(x["records"]) == len(y["records"]) for x, y in runs)
        finals = (abs(x["evaluation"]["final"]["loss_m"] - y["evaluation"]["final"]["loss_m"])
                  for x, y in runs)
        final = f"{largest(finals):.3f}" if whole else "— (other Θ)"
        epoch = largest(abs(p["loss_m"] - q["loss_m"])
                        for ps, qs in shared for p, q in zip(ps, qs, strict=True))
        same = all([p["theta"] for p in ps] == [q["theta"] for q in qs] for ps, qs in shared)
        counts = str(lengths[0]) if len(lengths) == 1 else f"{lengths[0]}–{lengths[-1]}"
        lines.append(f"| {task} | {method} | {len(runs)} | {counts} | {final} | {epoch:.3f} | "
                     f"{'yes' if same else 'no'} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="*", type=Path, help="two runs/ folders (default: the threaded rerun)")
    parser.add_argument("--prefix", action="store_true",
                        help="compare the epochs both runs have (runs of different budgets)")
    args = parser.parse_args()
    if len(args.runs) not in (0, 2):
        parser.error("give two runs/ folders, or none")
    a, b = args.runs or (RERUN, REFERENCE)
    print(table(a, b, args.prefix))


if __name__ == "__main__":
    main()
