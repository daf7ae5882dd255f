"""docs/optimisation.md is what the committed data makes: every generated block equals what `celebi
experiment report --all` renders from docs/results and docs/data (no simulation: the data alone) — each
committed experiment folder's comparison and causal maps, the overview, the maps' faithfulness — and
every figure the document shows is one that command draws."""

import re
from pathlib import Path

import pytest

from celebi.experiments.report import (
    REGISTRY,
    committed_reports,
    figure_paths,
    folder_blocks,
)

ROOT = Path(__file__).parents[2]
#: the document, each committed folder by the name of its blocks, the faithfulness blocks
REPORTS = committed_reports(ROOT / REGISTRY)
DOC, FOLDERS = REPORTS.document, REPORTS.folders


def _committed_blocks(text: str) -> dict[str, str]:
    return {m.group(1): m.group(2).strip() for m in
            re.finditer(r"<!-- begin ([a-z][\w-]+) -->\n(.*?)<!-- end \1 -->", text, re.S)}


@pytest.mark.parametrize("prefix", sorted(FOLDERS))
def test_the_documents_tables_are_what_the_committed_data_makes(prefix):
    results = FOLDERS[prefix]
    runs, summary, made = folder_blocks(results, prefix=prefix)
    assert runs, "no committed results"
    committed = _committed_blocks(DOC.read_text())
    assert set(made) <= set(committed), f"blocks missing in the document: {set(made) - set(committed)}"
    for name, markdown in made.items():
        assert committed[name] == markdown.strip(), (
            f"{name}: run `celebi experiment report --all`")
    assert (results / "summary.md").read_text() == "\n\n".join(made.values()) + "\n"


def test_the_overview_is_what_every_committed_folder_makes():
    from celebi.experiments.report import OVERVIEW_BLOCK, overview_markdown

    summaries = [folder_blocks(FOLDERS[name])[1] for name in REPORTS.overview]
    committed = _committed_blocks(DOC.read_text())
    assert committed[OVERVIEW_BLOCK] == overview_markdown(summaries).strip(), (
        "run `celebi experiment report --all`")


def test_the_faithfulness_of_the_maps_is_what_their_committed_json_makes():
    from celebi.experiments.maps_report import faithfulness_markdown

    committed = _committed_blocks(DOC.read_text())
    assert REPORTS.faithfulness, "no faithfulness block registered"
    for name, (reference, profile) in REPORTS.faithfulness.items():
        made = faithfulness_markdown(reference, profile)
        assert "entries strong in either map have the same sign" in made
        assert committed[name] == made, f"{name}: run `celebi experiment report --all`"


def test_every_figure_of_the_document_is_drawn_by_the_report_from_committed_data():
    """An image in docs/optimisation.md that `report --all` does not draw would be a figure no reader
    can rebuild."""
    from celebi.experiments.maps_report import map_figure_paths

    drawn = {p.resolve() for f in FOLDERS.values() for p in figure_paths(f)}
    drawn |= {p.resolve() for pair in REPORTS.faithfulness.values() for folder in pair
              for p in map_figure_paths(folder)}
    shown = {(DOC.parent / m).resolve() for m in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", DOC.read_text())}
    assert shown, "the document shows no figure"
    assert shown <= drawn, f"figures no command draws: {sorted(str(p) for p in shown - drawn)}"
    assert all(p.is_file() for p in shown)


def test_every_committed_folder_is_in_the_registry():
    """A results folder the registry does not list would be data no command reports."""
    folders = {p.parent for d in ("results", "data") for p in (ROOT / "docs" / d).glob("*/experiment.json")}
    folders -= {ROOT / "docs" / "data" / "threaded-rerun-excavate-1"}  # §4: scripts/compare_runs.py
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
    registry.write_text('document = "docs/optimisation.md"\n[blocks]\n[faithfulness]\n'
                        'causal-faithfulness = ["docs/data/causal/default"]\n')
    with pytest.raises(ConfigError, match="faithfulness.causal-faithfulness must be .reference folder"):
        committed_reports(registry)
    registry.write_text('document = "docs/optimisation.md"\noverview = ["comparison"]\n[blocks]\n')
    with pytest.raises(ConfigError, match="overview must be a list of names from .blocks."):
        committed_reports(registry)
    both = CliRunner().invoke(app, ["experiment", "report", str(FOLDERS["comparison"]), "--all"])
    assert both.exit_code == 2 and "FOLDER or --all, not both" in both.output
    neither = CliRunner().invoke(app, ["experiment", "report"])
    assert neither.exit_code == 2 and "or --all" in neither.output


def test_the_20_epoch_runs_begin_with_the_10_epoch_comparisons_runs_bit_for_bit():
    """docs/results/comparison-cpu-20-epochs (seeds 5–9) was made at the comparison's physics and
    optimiser code, at twice its budget: each run's first 10 epochs (CMA-ES: 40 evaluations) are the
    committed comparison's run, loss and Θ to the last bit — the longer budget only adds epochs."""
    import json

    long = FOLDERS["comparison-20-epochs"] / "runs"
    short = [FOLDERS[name] / "runs" for name in REPORTS.overview]
    compared = 0
    for path in sorted(long.glob("*/*/seed-*.json")):
        [other] = [s / path.relative_to(long) for s in short if (s / path.relative_to(long)).is_file()]
        a, b = json.loads(path.read_text()), json.loads(other.read_text())
        n = len(b["records"])
        assert len(a["records"]) == 2 * n and a["physics_fingerprint"] == b["physics_fingerprint"]
        for key in ("loss_m", "theta"):
            assert [r[key] for r in a["records"][:n]] == [r[key] for r in b["records"]], (path, key)
        compared += 1
    assert compared == 8 * 5 * 4


def test_what_the_second_ten_epochs_buy_is_what_the_script_makes_from_the_committed_runs():
    import subprocess
    import sys

    made = subprocess.run([sys.executable, str(ROOT / "scripts" / "budget_gain.py")], capture_output=True,
                          text=True, check=True).stdout
    assert _committed_blocks(DOC.read_text())["budget-gain"] == made.strip(), (
        "run `python scripts/budget_gain.py` and paste its table into §7's budget-gain block")
