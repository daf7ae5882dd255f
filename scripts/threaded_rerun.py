"""How far a threaded rerun of committed runs drifts: the excavate-1 runs of
docs/data/threaded-rerun-excavate-1 (made again on Taichi's thread pool at f39aaa0, physics 4efde44a50dc,
the same generated tasks byte for byte) against the same (method, seed) in
docs/results/comparison-cpu-subset (threaded too, at an earlier commit).

    .venv/bin/python scripts/threaded_rerun.py        # prints the table docs/optimisation.md §4 quotes
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).parents[1]
RERUN = ROOT / "docs" / "data" / "threaded-rerun-excavate-1" / "runs" / "excavate-1"
COMMITTED = ROOT / "docs" / "results" / "comparison-cpu-subset" / "runs" / "excavate-1"


def main() -> None:
    print("| method | runs | largest \\|Δ\\| of the evaluated final loss (mm) | "
          "largest \\|Δ\\| of a training epoch's loss (mm) | Θ identical in every epoch |")
    print("|---|---|---|---|---|")
    for method in sorted(p.name for p in RERUN.iterdir()):
        final, epoch, same = [], [], True
        for path in sorted((RERUN / method).glob("seed-*.json")):
            a, b = (json.loads(p.read_text()) for p in (path, COMMITTED / method / path.name))
            final.append(abs(a["evaluation"]["final"]["loss_m"] - b["evaluation"]["final"]["loss_m"]))
            epoch.append(max(abs(x["loss_m"] - y["loss_m"]) for x, y in zip(a["records"], b["records"],
                                                                            strict=True)))
            same &= [x["theta"] for x in a["records"]] == [y["theta"] for y in b["records"]]
        print(f"| {method} | {len(final)} | {max(final) * 1e3:.3f} | {max(epoch) * 1e3:.3f} | "
              f"{'yes' if same else 'no'} |")


if __name__ == "__main__":
    main()
