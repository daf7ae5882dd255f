"""The comparison in docs/optimisation.md is what the committed data makes: every generated block
equals what `celebi experiment report` renders from docs/results (no simulation: the data alone),
for each committed experiment folder and the name of its blocks."""

import re
from pathlib import Path

import pytest

from celebi.experiments.report import (
    REGISTRY,
    analyse,
    blocks,
    committed_reports,
    folder_name,
    load_experiment,
    load_runs,
    paired_runs,
)

ROOT = Path(__file__).parents[2]
#: the document, and the name of each committed folder's blocks in it → the folder
DOC, FOLDERS = committed_reports(ROOT / REGISTRY)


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
            f"{name}: run `celebi experiment report --all`")
    assert (results / "summary.md").read_text() == "\n\n".join(made.values()) + "\n"


def test_the_overview_is_what_every_committed_folder_makes():
    from celebi.experiments.report import OVERVIEW_BLOCK, overview_markdown

    summaries = [analyse(paired_runs(load_runs(f)), load_experiment(f)) | {"folder": folder_name(f)}
                 for f in FOLDERS.values()]
    committed = _committed_blocks(DOC.read_text())
    assert committed[OVERVIEW_BLOCK] == overview_markdown(summaries).strip(), (
        "run `celebi experiment report --all`")


def test_every_committed_folder_is_in_the_registry():
    """A results folder the registry does not list would be data no command reports."""
    folders = {p.parent for p in (ROOT / "docs" / "results").glob("*/experiment.json")}
    assert folders == set(FOLDERS.values()) and DOC == ROOT / "docs" / "optimisation.md"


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


def test_the_registry_names_a_bad_entry_and_report_wants_a_folder_or_all(tmp_path):
    from typer.testing import CliRunner

    from celebi.cli import app
    from celebi.errors import ConfigError

    registry = tmp_path / "docs" / "results" / "reports.toml"
    registry.parent.mkdir(parents=True)
    registry.write_text('document = "docs/optimisation.md"\n[blocks]\ncomparison = "docs/results/gone"\n')
    with pytest.raises(ConfigError, match="blocks.comparison = 'docs/results/gone' is not an experiment"):
        committed_reports(registry)
    both = CliRunner().invoke(app, ["experiment", "report", str(FOLDERS["comparison"]), "--all"])
    assert both.exit_code == 2 and "FOLDER or --all, not both" in both.output
    neither = CliRunner().invoke(app, ["experiment", "report"])
    assert neither.exit_code == 2 and "or --all" in neither.output
