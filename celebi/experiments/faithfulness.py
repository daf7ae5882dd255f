"""Is a cheap profile faithful to the default scene? Same causal-map signs, same method ranking.

    python -m celebi.experiments.faithfulness --maps DEFAULT.json PROFILE.json [--maps ...] \
        [--experiments OUT_DEFAULT OUT_PROFILE]

A map pair agrees on an entry (θn, λm) that is strong in either map when both give it the same
polarity; entries strong in only one map are listed, since "strong" depends on the noise of
each scene. Rankings: per task present in both experiments, the methods ordered by mean final
loss, and whether the two orders are the same (Kendall's τ beside it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy import stats

from celebi.causal.maps import CausalMap


def compare_maps(a: CausalMap, b: CausalMap) -> dict:
    """Every entry strong in either map: whether both give it the same polarity. An entry whose feature
    is undefined in one map (in most of its rollouts: n/a) has no sign there and is not compared."""
    rows, agree, total, undefined = [], 0, 0, 0
    for i, p in enumerate(a.params):
        for j, f in enumerate(a.features):
            sa, sb = bool(a.strong[i, j]), bool(b.strong[i, j])
            if not (sa or sb):
                continue
            strength = [float(m.estimate.strength[i, j]) if np.isfinite(m.estimate.strength[i, j]) else None
                        for m in (a, b)]
            same = None
            if None in strength:
                undefined += 1
            else:
                same = int(a.polarity[i, j]) == int(b.polarity[i, j]) and a.polarity[i, j] != 0
                total += 1
                agree += same
            rows.append({"param": p, "feature": f, "strong": [sa, sb],
                         "polarity": [int(a.polarity[i, j]), int(b.polarity[i, j])],
                         "strength": strength, "same_sign": same})
    both = [r for r in rows if all(r["strong"])]
    return {"entries": rows, "same_sign": agree, "compared": total, "undefined_in_one": undefined,
            "strong_in_both": len(both), "same_sign_strong_in_both": sum(bool(r["same_sign"]) for r in both)}


def compare_rankings(out_a: Path, out_b: Path) -> dict:
    ra = json.loads((Path(out_a) / "summary.json").read_text())["ranking"]
    rb = json.loads((Path(out_b) / "summary.json").read_text())["ranking"]
    result = {}
    for task in sorted(set(ra) & set(rb)):
        common = [m for m in ra[task] if m in rb[task]]
        order_b = [m for m in rb[task] if m in common]
        tau = stats.kendalltau([common.index(m) for m in common], [order_b.index(m) for m in common])[0]
        result[task] = {"a": common, "b": order_b, "same": common == order_b, "kendall_tau": float(tau)}
    return result


def markdown(maps: list[tuple[str, dict]], rankings: dict | None, labels=("default", "profile")) -> str:
    lines = []
    for name, c in maps:
        undefined = c.get("undefined_in_one", 0)
        lines += [f"**{name}**: {c['same_sign']} of {c['compared']} entries strong in either map have "
                  f"the same sign ({c['same_sign_strong_in_both']} of {c['strong_in_both']} strong in "
                  "both)" + (f"; {undefined} more strong in one map are undefined in the other (n/a)"
                             if undefined else "") + ".", "",
                  f"| θ | feature | strong ({labels[0]} / {labels[1]}) | signed strength ({labels[0]} / "
                  f"{labels[1]}) | same sign |", "|---|---|---|---|---|"]
        for r in c["entries"]:
            s = " / ".join("yes" if x else "no" for x in r["strong"])
            v = " / ".join("n/a" if x is None else f"{p * x:+.2f}"
                           for p, x in zip(r["polarity"], r["strength"], strict=True))
            same = "n/a" if r["same_sign"] is None else "yes" if r["same_sign"] else "**no**"
            lines.append(f"| {r['param']} | {r['feature']} | {s} | {v} | {same} |")
        lines.append("")
    if rankings:
        lines += [f"| task | ranking {labels[0]} | ranking {labels[1]} | same | Kendall τ |",
                  "|---|---|---|---|---|"]
        for task, r in rankings.items():
            lines.append(f"| {task} | {' < '.join(r['a'])} | {' < '.join(r['b'])} | "
                         f"{'yes' if r['same'] else 'no'} | {r['kendall_tau']:+.2f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", nargs=2, action="append", default=[], metavar=("DEFAULT", "PROFILE"))
    parser.add_argument("--experiments", nargs=2, metavar=("OUT_DEFAULT", "OUT_PROFILE"))
    args = parser.parse_args(argv)
    pairs = [(CausalMap.load(a), CausalMap.load(b)) for a, b in args.maps]
    maps = [(a.task, compare_maps(a, b)) for a, b in pairs]
    rankings = compare_rankings(*args.experiments) if args.experiments else None
    print(markdown(maps, rankings))


if __name__ == "__main__":
    main()
