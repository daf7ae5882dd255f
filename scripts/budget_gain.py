"""What the profile's second ten epochs buy: for every (task, method), the evaluated loss of the final
and of the best Θ (mean over the seeds both folders have) after 10 epochs — the committed comparison's
runs — and after 20 — the same runs continued (docs/results/comparison-cpu-20-epochs, whose first
10 epochs are those runs bit for bit: tests/experiments/test_committed_results.py). The table of
docs/optimisation.md §7 ("At the profile's 20 epochs") is this script's output.

    .venv/bin/python scripts/budget_gain.py            # prints the markdown table
"""

from __future__ import annotations

from pathlib import Path
from statistics import mean

from compare_runs import pairs  # scripts/ is the path's first entry when this runs as a script

ROOT = Path(__file__).parents[1]
LONG = ROOT / "docs" / "results" / "comparison-cpu-20-epochs" / "runs"
SHORT = [ROOT / "docs" / "results" / name / "runs"
         for name in ("comparison-cpu-e1-e2-l1", "comparison-cpu-rest")]
METHODS = ("causal", "rmsprop-0.1", "rmsprop-0.01", "cma-es")


Runs = dict[tuple[str, str], list[tuple[dict, dict]]]


def paired_runs(long: Path = LONG, short: list[Path] = SHORT) -> Runs:
    """(10-epoch run, 20-epoch run) of every finished run of ``long`` by task and method (matched as
    `compare_runs.pairs` matches the runs of two folders)."""
    found: Runs = {}
    for folder in short:
        for key, runs in pairs(long, folder).items():
            found.setdefault(key, []).extend((ten, twenty) for twenty, ten in runs)
    return found


def table(long: Path = LONG, short: list[Path] = SHORT) -> str:
    runs = paired_runs(long, short)
    seeds = sorted({b["seed"] for pairs in runs.values() for _, b in pairs})
    lines = [f"Evaluated loss (mm, mean over seeds {seeds[0]}–{seeds[-1]}, 4 fresh draws each) after 10 → 20 "
             "epochs; final Θ, and in brackets the best Θ. Lowest final mean of each task at 20 epochs "
             "in bold.",
             "",
             "| task | " + " | ".join(METHODS) + " |",
             "|---|" + "---|" * len(METHODS)]

    def loss(run: dict, which: str) -> float:
        return run["evaluation"][which]["loss_m"] * 1e3

    for task in sorted({t for t, _ in runs}):
        finals = {m: mean(loss(b, "final") for _, b in runs[task, m]) for m in METHODS if (task, m) in runs}
        lowest = min(finals.values())
        cells = []
        for m in METHODS:
            if (task, m) not in runs:
                cells.append("—")
                continue
            pairs = runs[task, m]
            f10, f20 = mean(loss(a, "final") for a, _ in pairs), finals[m]
            b10, b20 = mean(loss(a, "best") for a, _ in pairs), mean(loss(b, "best") for _, b in pairs)
            text = f"{f10:.2f} → {f20:.2f} ({b10:.2f} → {b20:.2f})"
            cells.append(f"**{text}**" if f20 == lowest else text)
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(table())
