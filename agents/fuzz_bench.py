"""The long fuzz run: `python -m agents.fuzz_bench --examples 1000` runs the suite's fuzz properties
(tests/agents/test_fuzz.py: random bytes to every queryable, mutated execute requests, well-formed
requests with one broken field, out-of-bounds capture grids) with that many hypothesis examples
each, against agents as processes, and writes the "fuzz" block of docs/benchmarks.md: examples per
property, queries sent, wall time, and the outcome (every answer named its problem, no internal
error, both agents up, the robot unmoved — or the failing property).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from celebi.report import update_benchmarks_doc

TESTS = Path(__file__).parents[1] / "tests" / "agents" / "test_fuzz.py"
# queries each example of a property sends (random bytes go to all four queryables)
QUERIES_PER_EXAMPLE = {"random_bytes": 4, "truncated_or_mutated": 1, "well_formed": 1, "capture_grids": 1}


def run(examples: int) -> dict:
    env = dict(os.environ, CELEBI_FUZZ_EXAMPLES=str(examples))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", str(TESTS), "-q", "-p", "no:xdist", "-rA",
                           "--hypothesis-show-statistics"], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    passed = re.findall(r"PASSED \S+::(test_\w+)", proc.stdout)
    failed = re.findall(r"FAILED \S+::(test_\w+)", proc.stdout)
    ran = {}  # property → the examples hypothesis really ran (it stops early on a small space)
    for name, block in re.findall(r"::test_(\w+?)_(?:get|are)\w*:\n(.*?)(?=\n\S|\Z)", proc.stdout, re.S):
        ran[name] = sum(int(n) for n in re.findall(r"(\d+) passing", block))
    queries = sum(n * next((q for k, q in QUERIES_PER_EXAMPLE.items() if name.startswith(k)), 1)
                  for name, n in ran.items())
    return {"examples": examples, "wall_s": wall, "passed": passed, "failed": failed, "ran": ran,
            "queries": queries, "returncode": proc.returncode, "tail": proc.stdout[-2000:]}


def markdown(r: dict) -> str:
    outcome = ("every answer named its problem, no internal error, both agents up, the robot unmoved"
               if r["returncode"] == 0 else f"FAILED: {', '.join(r['failed']) or 'see the run'}")
    return "\n".join([
        "### Fuzzing the agents (`python -m agents.fuzz_bench`)",
        "",
        f"Up to {r['examples']} hypothesis examples per property (tests/agents/test_fuzz.py; the suite runs "
        f"60), {len(r['passed']) + len(r['failed'])} properties, examples run: "
        + ", ".join(f"{k.replace('_', ' ')} {n}" for k, n in r["ran"].items())
        + f"; {r['queries']} queries to agents as processes over Zenoh on loopback, in {r['wall_s']:.0f} s: "
        f"{outcome}.",
    ])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=1000)
    parser.add_argument("--no-doc", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args(argv)
    if args.examples < 1:
        parser.error("--examples must be >= 1")
    r = run(args.examples)
    print(markdown(r))
    if r["returncode"] != 0:
        print(r["tail"])
    if not args.no_doc:
        update_benchmarks_doc("fuzz", markdown(r))
    sys.exit(r["returncode"])


if __name__ == "__main__":
    main()
