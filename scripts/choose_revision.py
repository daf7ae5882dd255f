"""The levelling revision's choice, fixed before its runs (docs/optimisation.md §7, *A revised levelling
rule*): of the two variants, the one with the lower mean evaluated final loss over level-1…4's design
seeds (0–4); within 0.05 mm of each other, causal@gradient-direction.

    .venv/bin/python scripts/choose_revision.py [docs/results/levelling-design]

Prints the chosen method (what the judgement on seeds 15–24 then ran) and, on stderr, both means.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

VARIANTS = ("causal@gradient-direction", "causal@no-hole-goal")
TIE_M = 0.05e-3
DESIGN = Path(__file__).parents[1] / "docs" / "results" / "levelling-design"


def choose(folder: Path) -> tuple[str, dict[str, float]]:
    means = {}
    for variant in VARIANTS:
        losses = [json.loads(p.read_text())["evaluation"]["final"]["loss_m"]
                  for p in sorted(folder.glob(f"runs/level-*/{variant}/seed-*.json"))]
        if len(losses) != 20:
            raise SystemExit(f"{folder}: {variant} has {len(losses)} finished runs, not 4 tasks × 5 seeds")
        means[variant] = sum(losses) / len(losses)
    a, b = (means[v] for v in VARIANTS)
    return (VARIANTS[0] if a <= b + TIE_M else VARIANTS[1]), means


def main() -> None:
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else DESIGN
    choice, means = choose(folder)
    print(json.dumps({"mean_evaluated_final_mm": {k: round(v * 1e3, 3) for k, v in means.items()},
                      "choice": choice}), file=sys.stderr)
    print(choice)


if __name__ == "__main__":
    main()
