"""Where an experiment's runs go: a local process pool or Ray, each run on the backend and the
resources its simulator really uses.

A run is one simulator. On the CPU it runs on Taichi's thread pool, every logical CPU of its
machine unless ``TI_CPU_MAX_NUM_THREADS`` says otherwise (`celebi.sim.runtime.cpu_threads`), so a
Ray task that reserved one CPU would share its node's cores with as many other runs as the node
has cores, each run oversubscribed that many times. A Ray task therefore reserves the threads it
runs on, and pins its worker's pool to that number (a node may have another core count than the
driver). On CUDA it reserves one GPU and one CPU (the host thread that launches the kernels).

``arch`` is resolved once, where the runs are sent from: ``auto`` is CUDA when the local machine
(pool) or the Ray cluster (``ray.cluster_resources()``) has a GPU, else the CPU; every run gets the
resolved backend, so a run never takes a GPU it did not reserve, and a node that lacks the GPU it
was given fails loudly instead of running on its CPU.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from typing import TYPE_CHECKING

from celebi.errors import ConfigError

if TYPE_CHECKING:  # the runtime module imports Taichi, whose banner a command line's error must not print
    from celebi.sim.runtime import LiveArch

logger = logging.getLogger(__name__)

EXECUTORS_HELP = "'local', 'ray' or 'ray:ADDRESS'"


@dataclass(frozen=True)
class TaskResources:
    """What one run reserves on a Ray cluster, and the backend it runs on."""

    arch: LiveArch
    num_cpus: int
    num_gpus: int

    def ray_options(self) -> dict:
        """Options of ``ray.remote``: the reservation, and on the CPU the worker's Taichi pool pinned
        to the CPUs reserved (Taichi reads ``TI_CPU_MAX_NUM_THREADS`` when it initialises)."""
        from celebi.sim.runtime import THREADS_VARIABLE

        options: dict = {"num_cpus": self.num_cpus, "num_gpus": self.num_gpus}
        if self.arch == "cpu":
            options["runtime_env"] = {"env_vars": {THREADS_VARIABLE: str(self.num_cpus)}}
        return options


def task_resources(arch: str, *, cluster_gpus: float, node_cpus: Sequence[float], threads: int,
                   field: str = "--arch") -> TaskResources:
    """One run's reservation on a cluster with ``cluster_gpus`` GPUs and nodes of ``node_cpus`` CPUs.

    ``arch`` (auto, cpu or cuda) is resolved against the cluster, not the driver: auto is CUDA when
    the cluster has a GPU. On the CPU the run reserves ``threads`` CPUs (`cpu_threads` of the
    driver), at most the largest node's: Ray would wait for ever for a task no node can hold.
    """
    from celebi.sim.runtime import check_arch, resolve_arch

    if check_arch(arch, field) == "cuda" and cluster_gpus < 1:
        raise ConfigError(f"{field}='cuda' was requested but the Ray cluster has no GPU; use 'auto' or 'cpu'")
    if resolve_arch(arch, cluster_gpus >= 1, field) == "cuda":
        return TaskResources("cuda", num_cpus=1, num_gpus=1)
    largest = int(max(node_cpus, default=0))
    if largest < 1:
        raise ConfigError("the Ray cluster has no node with a CPU to run on")
    if threads < 1:
        raise ConfigError(f"threads must be >= 1, got {threads}")
    if threads > largest:
        logger.warning("a run would use %d threads but the largest Ray node has %d CPUs: it uses %d",
                       threads, largest, largest)
    return TaskResources("cpu", num_cpus=min(threads, largest), num_gpus=0)


class LocalExecutor:
    """A ``spawn`` process pool of ``workers``: each worker builds its own Taichi runtime (a forked
    one would share the parent's) and keeps one simulator for all its runs."""

    def __init__(self, workers: int, arch: str = "auto"):
        from celebi.sim.runtime import check_arch, cuda_available, resolve_arch

        if workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        self.arch: LiveArch = resolve_arch(arch, check_arch(arch, "--arch") != "cpu" and cuda_available(),
                                           "--arch")

    def map(self, fn: Callable, jobs: list[tuple]) -> Iterator:
        """``fn(*job, arch=...)`` for every job, yielded as they finish. A job that raises ends the map at
        once: the jobs not started are cancelled (only those already running finish), so the error
        surfaces now and not after every other job has run; an experiment resumes where it stopped."""
        with ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(fn, *args, arch=self.arch) for args in jobs]
            try:
                for f in as_completed(futures):
                    yield f.result()
            except BaseException:  # a failed job, Ctrl-C, or a caller that stopped reading
                pool.shutdown(wait=False, cancel_futures=True)
                raise


class RayExecutor:
    """Ray at ``address`` (None: the Ray this process already joined, else ``RAY_ADDRESS`` or a new
    local one; ``auto``: the cluster this machine belongs to). Connects on the first `map`."""

    def __init__(self, address: str | None, arch: str = "auto", deterministic: bool = False):
        try:
            import ray  # noqa: F401
        except ImportError as e:
            raise ConfigError("--executor ray needs Ray: pip install 'celebi[cluster]'") from e
        from celebi.sim.runtime import check_arch

        self.address = address
        self.requested = check_arch(arch, "--arch")
        self.deterministic = deterministic  # a run on one CPU thread reserves one CPU
        self.resources: TaskResources | None = None

    def start(self) -> TaskResources:
        """Join (or start) Ray and size a run's reservation from what the cluster offers."""
        import ray

        from celebi.sim.runtime import cpu_threads

        if not ray.is_initialized():
            ray.init(address=self.address, log_to_driver=False, include_dashboard=False)
        if self.resources is None:
            node_cpus = [n["Resources"].get("CPU", 0.0) for n in ray.nodes() if n.get("Alive")]
            gpus = ray.cluster_resources().get("GPU", 0.0)
            self.resources = task_resources(self.requested, cluster_gpus=gpus, node_cpus=node_cpus,
                                            threads=cpu_threads(self.deterministic))
            logger.info("Ray runs reserve %s", self.resources)
        return self.resources

    @property
    def arch(self) -> LiveArch:
        return self.start().arch

    def map(self, fn: Callable, jobs: list[tuple]) -> Iterator:
        """``fn(*job, arch=...)`` for every job as a Ray task, yielded as they finish."""
        import ray

        resources = self.start()
        remote = ray.remote(**resources.ray_options())(fn)
        pending = [remote.remote(*args, arch=resources.arch) for args in jobs]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        except BaseException:  # as the local pool: the error now, the tasks not finished cancelled
            for ref in pending:
                ray.cancel(ref)
            raise


def make_executor(kind: str, workers: int = 1, arch: str = "auto",
                  deterministic: bool = False) -> LocalExecutor | RayExecutor:
    """``local`` (a pool of ``workers``), ``ray`` or ``ray:ADDRESS`` (a run reserves one CPU when
    ``deterministic``, else its thread pool's); a bad name, a missing Ray or an unavailable ``arch``
    fail here, before any work."""
    if kind == "local":
        return LocalExecutor(workers, arch)
    if kind == "ray" or kind.startswith("ray:"):
        return RayExecutor(kind.partition(":")[2] or None, arch, deterministic)
    raise ConfigError(f"--executor must be {EXECUTORS_HELP}, got {kind!r}")
