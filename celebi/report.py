"""Writing benchmark figures into docs/benchmarks.md, one section per benchmark.

Each benchmark owns the block between ``<!-- begin NAME -->`` and ``<!-- end NAME -->`` and
rewrites only that block, so benchmarks of different parts can be rerun independently.
"""

from __future__ import annotations

import re
from pathlib import Path

DEFAULT_BENCHMARKS_DOC = Path("docs/benchmarks.md")
_HEADER = (
    "# Benchmarks\n\n"
    "Figures written by the benchmark commands (never asserted in tests). Ratios are measured in one\n"
    "run on one machine; absolute numbers depend on the machine and its load.\n"
)


def update_benchmarks_doc(name: str, markdown: str, path: str | Path = DEFAULT_BENCHMARKS_DOC) -> Path:
    """Replace (or append) the section ``name`` of the benchmarks document with ``markdown``."""
    path = Path(path)
    text = path.read_text() if path.exists() else _HEADER
    block = f"<!-- begin {name} -->\n{markdown.rstrip()}\n<!-- end {name} -->"
    pattern = re.compile(rf"<!-- begin {re.escape(name)} -->.*?<!-- end {re.escape(name)} -->", re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _: block, text)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
