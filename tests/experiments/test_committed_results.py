"""The comparison in docs/optimisation.md is what the committed data makes: every generated block
equals what `celebi experiment report` renders from docs/results (no simulation: the data alone),
for each committed experiment folder and the name of its blocks."""

import re
from pathlib import Path

import pytest

from celebi.experiments.report import analyse, blocks, folder_name, load_experiment, load_runs, paired_runs

ROOT = Path(__file__).parents[2]
DOC = ROOT / "docs" / "optimisation.md"
#: the name of each folder's blocks in the document → the folder
FOLDERS = {"comparison": ROOT / "docs" / "results" / "comparison-cpu-subset",
           "comparison-head": ROOT / "docs" / "results" / "comparison-cpu-head"}


def _committed_blocks(text: str) -> dict[str, str]:
    return {m.group(1): m.group(2).strip() for m in
            re.finditer(r"<!-- begin (comparison-[\w-]+) -->\n(.*?)<!-- end \1 -->", text, re.S)}


@pytest.mark.parametrize("prefix", sorted(FOLDERS))
def test_the_documents_tables_are_what_the_committed_data_makes(prefix):
    results = FOLDERS[prefix]
    experiment = load_experiment(results)
    runs = paired_runs(load_runs(results))
    assert experiment and runs, "no committed results"
    summary = analyse(runs, experiment) | {"folder": folder_name(results)}
    made = blocks(summary, experiment, prefix)
    committed = _committed_blocks(DOC.read_text())
    assert set(made) <= set(committed)
    for name, markdown in made.items():
        assert committed[name] == markdown.strip(), (
            f"{name}: run `celebi experiment report {results} --blocks {prefix}`")
    assert (results / "summary.md").read_text() == "\n\n".join(made.values()) + "\n"


def test_a_second_experiment_names_its_own_blocks_in_the_same_document(tmp_path):
    """`celebi experiment report DIR --blocks NAME` rewrites NAME-… and leaves the other blocks alone."""
    import shutil

    from typer.testing import CliRunner

    from celebi.cli import app

    results = tmp_path / "second"
    shutil.copytree(FOLDERS["comparison"], results)
    doc = tmp_path / "doc.md"
    doc.write_text("<!-- begin comparison-table -->\nfirst\n<!-- end comparison-table -->\n"
                   "<!-- begin comparison-head-table -->\nstale\n<!-- end comparison-head-table -->\n")
    got = CliRunner().invoke(app, ["experiment", "report", str(results), "--docs", str(doc),
                                   "--blocks", "comparison-head"])
    assert got.exit_code == 0, got.output
    committed = _committed_blocks(doc.read_text())
    assert committed["comparison-table"] == "first"
    assert committed["comparison-head-table"].startswith("| task | seeds | method | evaluated loss")
    bad = CliRunner().invoke(app, ["experiment", "report", str(results), "--docs", str(doc),
                                   "--blocks", "A b"])
    assert bad.exit_code == 2 and "--blocks must be lower-case" in bad.output
