"""The comparison in docs/optimisation.md is what the committed data makes: every generated block
equals what `celebi experiment report` renders from docs/results (no simulation: the data alone)."""

import re
from pathlib import Path

from celebi.experiments.report import analyse, blocks, folder_name, load_experiment, load_runs, paired_runs

ROOT = Path(__file__).parents[2]
DOC = ROOT / "docs" / "optimisation.md"
RESULTS = ROOT / "docs" / "results" / "comparison-cpu-subset"


def _committed_blocks(text: str) -> dict[str, str]:
    return {m.group(1): m.group(2).strip() for m in
            re.finditer(r"<!-- begin (comparison-[\w-]+) -->\n(.*?)<!-- end \1 -->", text, re.S)}


def test_the_documents_tables_are_what_the_committed_data_makes():
    experiment = load_experiment(RESULTS)
    runs = paired_runs(load_runs(RESULTS))
    assert experiment and runs, "no committed results"
    summary = analyse(runs, experiment) | {"folder": folder_name(RESULTS)}
    made = blocks(summary, experiment)
    committed = _committed_blocks(DOC.read_text())
    assert set(made) <= set(committed)
    for name, markdown in made.items():
        assert committed[name] == markdown.strip(), f"{name}: run `celebi experiment report {RESULTS}`"
    assert (RESULTS / "summary.md").read_text() == "\n\n".join(made.values()) + "\n"
