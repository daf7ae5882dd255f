"""``celebi hw plan|urdf``: dry-run a saved waypoint path, exit status and stderr as a user sees them."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from celebi.geometry import Pose, Waypoint, WaypointPath
from hw.example_paths import excavation_path


def celebi(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "celebi.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def path_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("paths") / "excavate.json"
    excavation_path().save(path)
    return path


def test_plan_accepts_a_safe_path_and_saves_the_trajectory(tmp_path, path_file, hw_config):
    out = tmp_path / "traj.npz"
    q = ",".join(map(str, hw_config.home_q_rad))
    r = celebi("hw", "plan", str(path_file), f"--q-current={q}", "--save", str(out))
    assert r.returncode == 0, r.stderr
    assert "robot" in r.stdout and "simulator" in r.stdout and "all checks passed" in r.stdout
    np.testing.assert_allclose(np.load(out)["q_rad"][0], hw_config.home_q_rad)


def test_plan_refuses_an_unsafe_cell_with_status_1_on_stderr(tmp_path, path_file):
    config = tmp_path / "hw.toml"
    config.write_text("[safety]\nmax_duration_s = 1.0\n")
    out = tmp_path / "traj.npz"
    r = celebi("hw", "plan", str(path_file), "--hardware", str(config), "--save", str(out))
    assert r.returncode == 1 and r.stderr.startswith("error: REJECTED: duration")
    assert "Traceback" not in r.stderr
    assert not out.exists(), "a refused trajectory is never written"


def test_a_path_faster_than_the_speed_cap_is_refused_with_a_message(tmp_path):
    a, b = Pose((0.10, 0.06, 0.06)), Pose((0.15, 0.06, 0.06))
    fast = tmp_path / "fast.json"
    WaypointPath("stroke", (Waypoint(a, "start"), Waypoint(b, "push")), 0.5, 1.0, 0.01).save(fast)
    r = celebi("hw", "plan", str(fast))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "translational speed 0.5 m/s exceeds cartesian.max_velocity_mps 0.25 m/s" in r.stderr


def test_unreadable_input_exits_2_on_stderr(tmp_path, path_file):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    r = celebi("hw", "plan", str(bad))
    assert r.returncode == 2 and "cannot read the inputs" in r.stderr and "not valid JSON" in r.stderr
    cell = tmp_path / "cell.toml"
    cell.write_text("[shovel]\nblade_width = 'wide'\n")
    r = celebi("hw", "plan", str(path_file), "--cell", str(cell))
    assert r.returncode == 2 and "shovel.blade_width" in r.stderr and r.stdout == ""


def test_urdf_writes_the_model_and_python_m_hw_is_the_same_app(tmp_path):
    out = tmp_path / "ur5e.urdf"
    cmd = [sys.executable, "-m", "hw", "urdf", str(out), "--tcp=0,0,0.18,3.14159,0,0"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    text = out.read_text()
    assert '<robot name="ur5e">' in text and '<link name="tool"/>' in text
