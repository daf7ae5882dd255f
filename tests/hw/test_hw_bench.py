"""The hardware benchmark runs end to end and writes its own section of the benchmarks document."""

from __future__ import annotations

from hw import bench


def test_bench_writes_the_hw_section(tmp_path, capsys):
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\n<!-- begin sim -->\nsim figures\n<!-- end sim -->\n")
    bench.main(["--repeats", "1", "--no-sweep", "--doc", str(doc)])
    text = doc.read_text()
    assert "sim figures" in text, "other sections must be kept"
    assert (
        "<!-- begin hw -->" in text and "solves/s" in text and "| excavate (celebi.skills, Θ = 0) |" in text
    )
    assert "solves/s" in capsys.readouterr().out
