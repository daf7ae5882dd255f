"""``python -m hw plan``: dry-run a saved waypoint path, with a safety verdict and exit status."""

from __future__ import annotations

import numpy as np

from hw.__main__ import main
from hw.example_paths import excavation_path


def test_plan_cli_accepts_a_safe_path_and_saves_the_trajectory(tmp_path, capsys, cell):
    path = tmp_path / "excavate.json"
    excavation_path().save(path)
    out = tmp_path / "traj.npz"
    assert main(["plan", str(path), "--q-current", *map(str, cell.home_q_rad), "--save", str(out)]) == 0
    text = capsys.readouterr().out
    assert "robot" in text and "simulator" in text and "all checks passed" in text
    data = np.load(out)
    np.testing.assert_allclose(data["q_rad"][0], cell.home_q_rad)


def test_plan_cli_rejects_an_unsafe_cell_with_status_1(tmp_path, capsys):
    path = tmp_path / "excavate.json"
    excavation_path().save(path)
    cell = tmp_path / "cell.toml"
    cell.write_text("[safety]\nmax_duration_s = 1.0\n")
    assert main(["plan", str(path), "--cell", str(cell)]) == 1
    assert "REJECTED: duration" in capsys.readouterr().out


def test_plan_cli_reports_unreadable_input_with_status_2(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["plan", str(bad)]) == 2
    assert "cannot read the inputs" in capsys.readouterr().out


def test_urdf_subcommand_writes_the_model(tmp_path):
    out = tmp_path / "ur5e.urdf"
    assert main(["urdf", str(out)]) == 0
    assert '<robot name="ur5e">' in out.read_text()
