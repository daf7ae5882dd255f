"""`celebi experiment --executor ray` on a real, local Ray started by the test: an interrupted
experiment resumes without rerunning its finished runs, each run reserves and runs on the one
thread it was given, and the runs equal the same runs on the local pool (one thread: bit-reproducible).

Needs the `cluster` extra (``pip install -e '.[cluster]'``, which CI installs); skipped without it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from celebi.cli import app
from celebi.experiments.runner import RunSpec, run_experiment

ray = pytest.importorskip("ray", reason="needs Ray, the 'cluster' extra: pip install -e '.[cluster]'")

TINY = Path(__file__).parent / "tiny" / "tiny.toml"
KW = dict(profile=str(TINY), tasks=["excavate-1"], methods=["cma-es"], epochs=1, progress=False)


@pytest.fixture(scope="module")
def local_ray():
    """A Ray of two CPUs on this machine alone (``address="local"``: never a cluster RAY_ADDRESS names),
    without its dashboard, shut down after this file."""
    ray.init(address="local", num_cpus=2, num_gpus=0, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _untimed(data):
    """``data`` without its wall and CPU times (at any depth): what a run computed, not how fast."""
    if isinstance(data, dict):
        return {k: _untimed(v) for k, v in data.items() if "time" not in k}
    if isinstance(data, list):
        return [_untimed(v) for v in data]
    return data


def _comparable(run: dict) -> dict:
    """What a run computed: its epochs, its optimiser's state and its fresh-draw evaluation."""
    return _untimed({k: run[k] for k in ("records", "evaluation", "method_state")})


@pytest.mark.slow
def test_an_interrupted_experiment_resumes_on_ray_and_equals_a_local_run(local_ray, tmp_path, monkeypatch):
    """Seed 0 finished, seed 1 interrupted after an epoch: `celebi experiment --executor ray` reruns seed
    1 only, and both runs are the local pool's, number for number. The local runs come first: their
    process compiles the scene's kernels into Taichi's offline cache as it exits, and the Ray worker
    loads them (a fresh machine otherwise compiles twice, most of this test's time)."""
    monkeypatch.setenv("TI_CPU_MAX_NUM_THREADS", "1")   # every run on one thread: one CPU each, reproducible
    specs = [RunSpec("excavate-1", "cma-es", s) for s in (0, 1)]
    local, out = tmp_path / "local", tmp_path / "ray"
    assert run_experiment(local, seeds=[0, 1], executor="local", arch="cpu", **KW) == specs  # Ray has no GPU

    assert run_experiment(out, seeds=[0], executor="ray", **KW) == specs[:1]
    finished = specs[0].json_path(out)
    stamp = finished.stat().st_mtime_ns
    interrupted = json.loads(finished.read_text()) | {"seed": 1, "complete": False}
    interrupted["records"] = interrupted["records"][:1]
    specs[1].json_path(out).write_text(json.dumps(interrupted))
    result = CliRunner().invoke(app, [
        "experiment", "--executor", "ray", "--arch", "auto", "--profile", str(TINY), "--tasks", "excavate-1",
        "--seeds", "0,1", "--methods", "cma-es", "--epochs", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "2 complete runs" in result.output
    assert finished.stat().st_mtime_ns == stamp                        # the finished run was not rerun
    assert run_experiment(out, seeds=[0, 1], executor="ray", **KW) == []

    on_ray = [json.loads(s.json_path(out).read_text()) for s in specs]
    for run, spec in zip(on_ray, specs, strict=True):
        assert run["complete"] and run["runtime"] == {"arch": "cpu", "cpu_threads": 1}
        assert _comparable(run) == _comparable(json.loads(spec.json_path(local).read_text())), spec
    assert on_ray[0]["records"] != on_ray[1]["records"]               # the seeds are different runs
