"""Where results go: a new run folder under ``runs/``, and benchmark figures into docs/benchmarks.md.

Every command that writes a report without being told where writes it to a new folder
``runs/<name>-<date>-<time>`` (`new_run_folder`), never into the working directory itself.
Each benchmark owns the block between ``<!-- begin NAME -->`` and ``<!-- end NAME -->`` and
rewrites only that block, so benchmarks of different parts can be rerun independently.
"""

from __future__ import annotations

import re
from datetime import datetime
from pathlib import Path

#: where report folders go unless a command is told (relative to the working directory; ignored by git)
RUNS_DIR = Path("runs")


def new_run_folder(name: str) -> Path:
    """A new folder ``runs/<name>-<date>-<time>`` (not created; a suffix keeps two of the same second
    apart)."""
    base = RUNS_DIR.absolute() / f"{name}-{datetime.now():%Y%m%d-%H%M%S}"
    path, n = base, 1
    while path.exists():
        path, n = Path(f"{base}-{n}"), n + 1
    return path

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


def save_figure(fig, path: str | Path, dpi: int = 120, tight: bool = True) -> Path:
    """Write a matplotlib figure as a PNG at ``path`` (its folder made), laid out tight, and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
