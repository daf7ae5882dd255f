"""What a run reserves where it is sent (`celebi.experiments.executors`): on the CPU the threads its
simulator runs on, pinned on the worker; on a cluster with GPUs one GPU and CUDA; never one CPU for
a run that uses them all. The Ray path is checked here against a stand-in for Ray's API, so it runs
without Ray; tests/experiments/test_experiment_ray.py runs it on a real one."""

from __future__ import annotations

import functools
import sys
import time
import types
from pathlib import Path

import pytest

from celebi.errors import ConfigError
from celebi.experiments.executors import (
    LocalExecutor,
    RayExecutor,
    TaskResources,
    make_executor,
    task_resources,
)
from celebi.sim.runtime import cuda_available


def test_a_cpu_run_reserves_the_threads_it_runs_on_and_pins_them():
    r = task_resources("cpu", cluster_gpus=4, node_cpus=[16, 32], threads=8)
    assert r == TaskResources("cpu", num_cpus=8, num_gpus=0)
    assert r.ray_options() == {"num_cpus": 8, "num_gpus": 0,
                               "runtime_env": {"env_vars": {"TI_CPU_MAX_NUM_THREADS": "8"}}}


def test_a_run_never_reserves_more_cpus_than_the_largest_node_has(caplog):
    r = task_resources("auto", cluster_gpus=0, node_cpus=[2, 4], threads=16)
    assert r == TaskResources("cpu", num_cpus=4, num_gpus=0)
    assert r.ray_options()["runtime_env"]["env_vars"]["TI_CPU_MAX_NUM_THREADS"] == "4"
    assert "largest Ray node has 4 CPUs" in caplog.text


def test_auto_on_a_cluster_with_a_gpu_reserves_one_gpu_and_runs_cuda():
    r = task_resources("auto", cluster_gpus=2, node_cpus=[8], threads=8)
    assert r == TaskResources("cuda", num_cpus=1, num_gpus=1)
    assert r.ray_options() == {"num_cpus": 1, "num_gpus": 1}       # the host pool is not pinned on CUDA
    assert task_resources("cuda", cluster_gpus=1, node_cpus=[8], threads=8).arch == "cuda"


def test_bad_requests_are_errors_naming_the_option():
    with pytest.raises(ConfigError, match="--arch='cuda' was requested but the Ray cluster has no GPU"):
        task_resources("cuda", cluster_gpus=0, node_cpus=[8], threads=2)
    with pytest.raises(ConfigError, match="--arch must be 'auto', 'cpu' or 'cuda', got 'gpu'"):
        task_resources("gpu", cluster_gpus=1, node_cpus=[8], threads=2)
    with pytest.raises(ConfigError, match="no node with a CPU"):
        task_resources("cpu", cluster_gpus=0, node_cpus=[], threads=2)
    with pytest.raises(ConfigError, match="--executor must be 'local', 'ray' or 'ray:ADDRESS', got 'dask'"):
        make_executor("dask")
    with pytest.raises(ConfigError, match="--workers must be >= 1, got 0"):
        make_executor("local", workers=0)


@pytest.mark.skipif(cuda_available(), reason="checks the CPU fallback: this machine has CUDA")
def test_the_local_pool_resolves_auto_to_the_cpu_here_and_refuses_cuda():
    assert LocalExecutor(1, "auto").arch == "cpu" and LocalExecutor(1, "cpu").arch == "cpu"
    with pytest.raises(ConfigError, match="--arch='cuda' was requested but no CUDA device"):
        make_executor("local", arch="cuda")


class FakeRay(types.ModuleType):
    """Ray's API as the executor uses it, running each task inline and recording what it reserved."""

    def __init__(self, nodes: list[dict], gpus: float):
        super().__init__("ray")
        self._nodes, self._gpus, self.options, self.inits, self.cancelled = nodes, gpus, [], [], []

    def is_initialized(self):
        return bool(self.inits)

    def init(self, **kwargs):
        self.inits.append(kwargs)

    def nodes(self):
        return self._nodes

    def cluster_resources(self):
        return {"CPU": sum(n["Resources"]["CPU"] for n in self._nodes if n["Alive"]), "GPU": self._gpus}

    def remote(self, **options):
        self.options.append(options)
        # a task's reference runs it when it is got, as a task finishes only when it is waited for
        return lambda fn: types.SimpleNamespace(remote=lambda *a, **kw: functools.partial(fn, *a, **kw))

    def wait(self, pending, num_returns):
        return pending[:num_returns], pending[num_returns:]

    def get(self, ref):
        return ref()

    def cancel(self, ref):
        self.cancelled.append(ref)


def job(n: int, arch: str = "auto") -> tuple[int, str]:
    return n, arch


@pytest.mark.parametrize("arch, gpus, expected, reserved", [
    ("auto", 0, "cpu", {"num_cpus": 3, "num_gpus": 0,
                        "runtime_env": {"env_vars": {"TI_CPU_MAX_NUM_THREADS": "3"}}}),
    ("auto", 1, "cuda", {"num_cpus": 1, "num_gpus": 1}),
    ("cpu", 1, "cpu", {"num_cpus": 3, "num_gpus": 0,
                       "runtime_env": {"env_vars": {"TI_CPU_MAX_NUM_THREADS": "3"}}}),
])
def test_ray_tasks_reserve_what_their_simulator_uses(monkeypatch, arch, gpus, expected, reserved):
    """The driver's thread count (here TI_CPU_MAX_NUM_THREADS=3), the live nodes only (a dead node
    with more CPUs does not count), and the resolved backend handed to every task."""
    nodes = [{"Alive": True, "Resources": {"CPU": 8.0}}, {"Alive": False, "Resources": {"CPU": 64.0}}]
    fake = FakeRay(nodes, gpus)
    monkeypatch.setitem(sys.modules, "ray", fake)
    monkeypatch.setenv("TI_CPU_MAX_NUM_THREADS", "3")
    executor = make_executor("ray:10.0.0.1:6379", arch=arch)
    assert isinstance(executor, RayExecutor) and not fake.inits           # connects on first use only
    assert sorted(executor.map(job, [(1,), (2,)])) == [(1, expected), (2, expected)]
    assert fake.options == [reserved]
    assert fake.inits == [{"address": "10.0.0.1:6379", "log_to_driver": False, "include_dashboard": False}]


def fail_first(n: int, folder: str, arch: str = "auto") -> int:
    """Job 0 fails at once; every other job takes a while and leaves a file."""
    if n == 0:
        raise ValueError("run 0 failed")
    time.sleep(0.2)
    (Path(folder) / f"job-{n}").touch()
    return n


def test_a_failed_job_stops_the_local_pool_at_once_and_cancels_the_jobs_not_started(tmp_path):
    """The error reaches the caller when that job fails, not after the other 19 have run (an
    experiment's progress bar froze until then)."""
    jobs = [(n, str(tmp_path)) for n in range(20)]
    with pytest.raises(ValueError, match="run 0 failed"):
        list(LocalExecutor(1, "cpu").map(fail_first, jobs))
    ran = len(list(tmp_path.glob("job-*")))
    assert ran <= 3, f"{ran} jobs ran after the failure"   # at most those already handed to the worker


def test_a_failed_ray_task_cancels_the_tasks_not_finished(monkeypatch, tmp_path):
    fake = FakeRay([{"Alive": True, "Resources": {"CPU": 2.0}}], 0)
    monkeypatch.setitem(sys.modules, "ray", fake)
    jobs = [(n, str(tmp_path)) for n in range(5)]
    with pytest.raises(ValueError, match="run 0 failed"):
        list(make_executor("ray", arch="cpu").map(fail_first, jobs))
    assert len(fake.cancelled) == 4 and not list(tmp_path.glob("job-*"))


def test_ray_missing_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)                 # `import ray` raises ImportError
    with pytest.raises(ConfigError, match=r"--executor ray needs Ray: pip install 'celebi\[cluster\]'"):
        make_executor("ray")
