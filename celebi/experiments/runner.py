"""The comparison: tasks × seeds × methods, each run independent, resumable, on a pool or on Ray.

Layout of an experiment folder::

    OUT/experiment.json                     what was asked (profile, tasks, seeds, methods, epochs),
                                            the held-out seeds, the git commit and the physics
                                            fingerprint the runs were made at, and each finished
                                            invocation's wall time ("sessions": what it cost)
    OUT/causal/<task>.json (+ _map.png, _response.png)  the causal maps used, computed once before
                                            the runs (and cached in $CELEBI_CACHE/causal)
    OUT/runs/<task>/<method>/seed-<S>.json  one run: settings, one record per epoch, "complete", the
                                            method's state, its causal map's cost, the final and best
                                            Θ read on fresh draws (`celebi.experiments.evaluate`), and
                                            the backend and CPU threads it ran on ("runtime")
    OUT/runs/<task>/<method>/seed-<S>.csv   the same per epoch, one row each
    OUT/summary.{md,json}, OUT/figures/     written by `celebi.experiments.report`

A run whose JSON is complete with the same settings is never recomputed, so an interrupted
experiment continues where it stopped (`celebi experiment` again with the same OUT). Runs go to a
local process pool by default (``spawn``: each worker builds its own Taichi runtime and keeps
one simulator for all its runs) or to Ray (``ray`` or ``ray:ADDRESS``), on CUDA where there is one
(``arch``; `celebi.experiments.executors` says what a Ray task reserves).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import subprocess
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from celebi.causal.ace import AceConfig
from celebi.errors import ConfigError
from celebi.experiments.budget import DEFAULT_GRADIENT_COST_RATIO, map_cost
from celebi.experiments.evaluate import EvaluationConfig, evaluate_run
from celebi.experiments.executors import make_executor
from celebi.experiments.optimise import COMPARISON, EXPERIMENT_METHODS, RunSettings, run_method
from celebi.optim.methods import method as method_row
from celebi.tasks.profiles import Profile, load_profile
from celebi.tasks.sources import CELEBI, update_with_files

ALL_TASKS = tuple(f"excavate-{k}" for k in range(1, 5)) + tuple(f"level-{k}" for k in range(1, 5))
#: the seeds no rule was designed on (seeds 0–4 were seen while the rules were made): reported apart
HELD_OUT_SEEDS = tuple(range(5, 15))
_SIMULATORS: dict[tuple, object] = {}


@dataclass(frozen=True)
class RunSpec:
    task: str
    method: str
    seed: int

    def json_path(self, out: Path) -> Path:
        return Path(out) / "runs" / self.task / self.method / f"seed-{self.seed}.json"


def method_sources() -> list[Path]:
    """The files that decide an optimisation's steps (not its rollouts: `physics_sources`)."""
    files = [f for package in ("optim", "causal") for f in sorted((CELEBI / package).glob("*.py"))
             if f.name not in ("cli.py", "plots.py")]
    return files + [CELEBI / "experiments" / "optimise.py", CELEBI / "tasks" / "estimators.py"]


def method_fingerprint() -> str:
    h = hashlib.sha256()
    update_with_files(h, method_sources())
    return h.hexdigest()[:12]


def _settings_dict(profile: Profile, epochs: int, ace: AceConfig, samplings: int,
                   gradient_cost_ratio: float = DEFAULT_GRADIENT_COST_RATIO,
                   evaluation: EvaluationConfig | None = None, deterministic: bool = True) -> dict:
    """What a finished run must have been run with to be kept: the profile's physics and tasks, the
    optimiser and guidance code and their configs, the budget's cost ratio, the evaluation (a
    changed rule reruns, never reuses, a run) and whether it ran on one CPU thread (``deterministic``:
    then the run is bit-reproducible at its commit; on a thread pool it agrees only to rounding, which
    an optimiser amplifies)."""
    run = RunSettings(epochs=epochs, samplings=samplings, gradient_cost_ratio=gradient_cost_ratio)
    return {"profile": profile.name, "fingerprint": profile.fingerprint(), "epochs": epochs,
            "ace": ace.model_dump(), "methods_fingerprint": method_fingerprint(), "run": run.to_dict(),
            "evaluation": (evaluation or EvaluationConfig()).model_dump(),
            "deterministic": bool(deterministic)}


def git_state() -> dict:
    """The commit the runs were made at and the tracked files that differed from it (a reader can
    tell whether the physics of the data is that commit's)."""
    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=CELEBI.parent, capture_output=True, text=True,
                                  timeout=30, check=False).stdout
        except (OSError, subprocess.SubprocessError):
            return ""
    dirty = [line[3:] for line in git("status", "--porcelain", "--untracked-files=no").splitlines() if line]
    return {"commit": git("rev-parse", "HEAD").strip() or None, "modified_files": dirty}


def tasks_sharing_map(task: str) -> int:
    """How many of the eight tasks share ``task``'s causal map: excavate-1…4 start from one state
    (one map, docs/optimisation.md §2), each levelling task from its own."""
    return 4 if task.startswith("excavate") else 1


def is_finished(spec: RunSpec, out: Path, settings: dict) -> bool:
    path = spec.json_path(out)
    if not path.is_file():
        return False
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError:
        return False
    return bool(data.get("complete")) and data.get("settings") == settings


def simulator_for(task, arch: str = "auto", n_envs: int = 1, deterministic: bool = False):
    """One simulator per worker process, scene, ``arch``, batch size ``n_envs`` and ``deterministic``
    (one CPU thread; each new scene compiles its kernels).

    Shared by every task of the scene with the same particle count; valid only for rollouts that
    pass their start particles explicitly, as every rollout with an environment sample does. A
    simulator whose Taichi runtime was re-initialised since (another arch or precision) is rebuilt.
    """
    from celebi.sim import load_scene
    from celebi.sim.runtime import cuda_available, current_runtime, resolve_arch
    from celebi.tasks import make_simulator

    scene = load_scene(task.scene_path())
    arch = resolve_arch(arch, arch != "cpu" and cuda_available())  # "auto" and what it stands for: one
    key = (scene.model_dump_json(), task.spec.particle_volume_m3, arch, n_envs, bool(deterministic))
    sim = _SIMULATORS.get(key)
    n = None if task.initial_particles is None else len(task.initial_particles)
    live = current_runtime()
    stale = sim is not None and (live is None or live.generation != sim.runtime.generation)
    if sim is None or stale or (n is not None and n != sim.n_particles):
        sim = _SIMULATORS[key] = make_simulator(task, arch=arch, scene=scene, n_envs=n_envs,
                                                deterministic=deterministic)
    return sim


def _write_csv(path: Path, records: list[dict]) -> None:
    rows = []
    for r in records:
        keys = ("epoch", "loss_m", "best_loss_m", "wall_time_s", "cpu_time_s", "rollouts", "phase")
        row = {k: r.get(k) for k in keys}
        row |= {f"theta_{i}": v for i, v in enumerate(r["theta"])}
        row |= {f"grad_{i}": v for i, v in enumerate(r["grad"] or [])}
        row |= {f"lr_{i}": v for i, v in enumerate(r["lr"] or [])}
        row |= {f"sign_{i}": v for i, v in enumerate(r["signs"] or [])}
        row |= {k: v for k, v in r["features"].items()}
        rows.append(row)
    fields = list(dict.fromkeys(k for row in rows for k in row))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def write_run(path: Path, spec: RunSpec, settings: dict, records: list[dict], complete: bool,
              meta: dict | None = None) -> None:
    """Write the run's JSON (atomically: a half-written file never looks finished) and CSV."""
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"task": spec.task, "method": spec.method, "seed": spec.seed, "settings": settings,
            "complete": complete, "records": records, **(meta or {})}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)
    _write_csv(path.with_suffix(".csv"), records)


def _task(task_dir: str, name: str):
    from celebi.tasks import Task

    return Task.load(Path(task_dir) / f"{name}.toml")


def run_one(task_dir: str, spec: RunSpec, out: str, settings: dict, arch: str = "auto") -> dict:
    """One run in this process (the pool's and Ray's unit of work); returns its last record.

    ``task_dir`` and ``settings`` are fixed by `run_experiment` when the experiment starts, so
    every run of it uses the same tasks even if the source changes while it runs. ``arch`` is not a
    setting: the backends agree to rounding, and a run is kept whichever made it (its JSON says).
    """
    return run_group(task_dir, [spec], out, settings, arch)[0]


class RunFailed(RuntimeError):
    """A run of an experiment raised: which run, and why. The runs finished before it are kept, so the
    same command resumes the experiment."""


def run_group(task_dir: str, specs: list[RunSpec], out: str, settings: dict,
              arch: str = "auto") -> list[dict]:
    """Runs of one task and method, several seeds, in this process: one at a time for one spec
    (`run_one`), else in lockstep on a batch simulator of their number (`run_methods`: the same
    records as one at a time, to rounding; ``--batch``). Returns each run's last record; a run that
    raises is a `RunFailed` naming it."""
    try:
        return _run_group(task_dir, specs, out, settings, arch)
    except ConfigError:
        raise
    except Exception as e:
        names = ", ".join(f"{s.task}/{s.method}/seed-{s.seed}" for s in specs)
        raise RunFailed(f"run {names} failed: {type(e).__name__}: {e}") from e


def _run_group(task_dir: str, specs: list[RunSpec], out: str, settings: dict, arch: str) -> list[dict]:
    from celebi.causal.interventions import causal_map
    from celebi.experiments.optimise import run_methods
    from celebi.sim import load_scene
    from celebi.tasks import default_batch_size

    spec0, out_dir = specs[0], Path(out)
    ace_config = method_ace(spec0.method, settings)
    if any((s.task, s.method) != (spec0.task, spec0.method) for s in specs):
        raise ConfigError("run_group: every run of a group has the same task and method")
    task = _task(task_dir, spec0.task)
    n_envs = 1 if len(specs) == 1 else default_batch_size(
        len(specs), task.n_particles(load_scene(task.scene_path())), max_envs=len(specs) + 1)
    sim = simulator_for(task, arch, n_envs, bool(settings.get("deterministic", False)))
    cmap = None
    if method_row(spec0.method, EXPERIMENT_METHODS).needs_causal_map:
        cmap = causal_map(task, sim=sim, config=ace_config, progress=False)
    records: list[list[dict]] = [[] for _ in specs]
    t0 = time.perf_counter()

    def on_epoch(i: int, rec) -> None:
        records[i].append(rec.to_dict())
        write_run(specs[i].json_path(out_dir), specs[i], settings, records[i], complete=False)

    run_settings = RunSettings.from_dict(settings["epochs"], settings["run"])
    if len(specs) == 1:
        done = [run_method(task, spec0.method, spec0.seed, sim, run_settings, causal_map=cmap,
                           on_epoch=lambda rec: on_epoch(0, rec))]
    else:
        done = run_methods(task, spec0.method, [s.seed for s in specs], sim, run_settings, causal_map=cmap,
                           on_epoch=on_epoch)
    wall_s = (time.perf_counter() - t0) / len(specs)
    out_records = []
    for spec, run, recs in zip(specs, done, records, strict=True):
        opt = run.optimiser
        evaluation = evaluate_run(task, opt.recommendation(), opt.best.theta, spec.seed, sim,
                                  EvaluationConfig(**settings["evaluation"]), run_settings.noise)
        meta = {"wall_time_s": wall_s, "sim_cpu_time_s": recs[-1]["cpu_time_s"],
                "physics_fingerprint": settings["fingerprint"],
                "causal_map": None if cmap is None else cmap.key,
                "causal_map_cost": (None if cmap is None
                                    else map_cost(cmap.rollouts, tasks_sharing_map(spec.task))),
                "method_state": opt.state(), "evaluation": evaluation,
                "target_features": task.target_features().to_dict(), "n_particles": sim.n_particles,
                "runtime": {"arch": sim.runtime.arch, "cpu_threads": sim.runtime.cpu_threads},
                "lockstep_runs": len(specs)}
        write_run(spec.json_path(out_dir), spec, settings, recs, complete=True, meta=meta)
        out_records.append({"spec": [spec.task, spec.method, spec.seed], **recs[-1]})
    return out_records


def method_ace(method: str, settings: dict) -> AceConfig:
    """How ``method``'s causal maps are estimated: the experiment's ACE settings, or the ablation's
    number of samples (`celebi.optim.methods.ABLATIONS`)."""
    samples = method_row(method, EXPERIMENT_METHODS).ace_samples
    return AceConfig(**(settings["ace"] | ({"samples": samples} if samples else {})))


def maps_job(task_dir: str, tasks: list[str], out: str, settings: dict, methods: Iterable[str] = ("causal",),
             arch: str = "auto") -> dict:
    """The causal maps of ``tasks`` that ``methods`` use (tasks with the same start state share a map:
    `map_groups` gives each job one such group), saved as OUT/causal/<task>.json, or
    <task>@ace-samples-N.json for an ablation's."""
    from celebi.causal.interventions import causal_map
    from celebi.causal.plots import save_map_files
    from celebi.sim import load_scene
    from celebi.tasks import default_batch_size

    default = AceConfig(**settings["ace"])
    aces = {ace.samples: ace for ace in (method_ace(m, settings) for m in methods
                                         if method_row(m, EXPERIMENT_METHODS).needs_causal_map)}
    keys = {}
    for name in tasks:
        task = _task(task_dir, name)
        for ace in aces.values():
            rollouts = task.skill.n_params * len(ace.betas) * ace.samples  # in batches (`rollout_many`)
            batch = default_batch_size(rollouts, task.n_particles(load_scene(task.scene_path())))
            sim = simulator_for(task, arch, batch, bool(settings.get("deterministic", False)))
            cmap = causal_map(task, sim=sim, config=ace, progress=False)
            label = name if ace == default else f"{name}@ace-samples-{ace.samples}"
            save_map_files(cmap, Path(out) / "causal" / label)
            keys[label] = cmap.key
    return keys


def map_groups(task_dir: str, tasks: Iterable[str], ace: AceConfig) -> list[list[str]]:
    """``tasks`` grouped by the causal map they share (the same cache key: start state, skill, scene
    and settings; excavate-1…4 share one, each levelling task has its own), so that each map is
    estimated once, by one job, and different maps by different workers at the same time."""
    import numpy as np

    from celebi.causal.interventions import cache_key
    from celebi.sim import load_scene
    from celebi.tasks.environment import EnvironmentNoise

    groups: dict[str, list[str]] = {}
    for name in tasks:
        task = _task(task_dir, name)
        reference = np.zeros(task.skill.n_params)
        key = cache_key(task, load_scene(task.scene_path()), ace, EnvironmentNoise(), reference)
        groups.setdefault(key, []).append(name)
    return list(groups.values())


def run_experiment(out: str | Path, *, profile: str = "cpu", tasks: Iterable[str] = ALL_TASKS,
                   seeds: Iterable[int] = range(5), methods: Iterable[str] = COMPARISON,
                   epochs: int | None = None, ace: AceConfig | None = None, executor: str = "local",
                   workers: int = 1, progress: bool = True, samplings: int | None = None,
                   gradient_cost_ratio: float = DEFAULT_GRADIENT_COST_RATIO,
                   evaluation: EvaluationConfig | None = None,
                   held_out: Iterable[int] = HELD_OUT_SEEDS, arch: str = "auto",
                   batch: int = 1, deterministic: bool = True) -> list[RunSpec]:
    """Run every (task, method, seed) not finished yet; returns the specs that were run now.

    ``samplings`` (default: the profile's): the environment draws each epoch's expected rollout
    averages over (1: one rollout per epoch). ``gradient_cost_ratio``: a gradient rollout's cost in
    forward rollouts, which sets CMA-ES's budget (`celebi.experiments.budget`). ``held_out``: the
    seeds the report keeps apart from the others (recorded in experiment.json before any run).
    ``arch``: auto (CUDA where the pool's machine or the Ray cluster has a GPU), cpu or cuda.
    ``batch``: up to this many seeds of a task and method run in lockstep in one job, on one batch
    simulator (`run_group`; 1: every run its own job, seeds before methods). ``deterministic``: each run
    on one CPU thread, bit-reproducible (with as many workers as cores it costs no throughput)."""
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ConfigError(f"--batch must be an integer >= 1 (seeds run in lockstep), got {batch!r}")
    prof = load_profile(profile)
    tasks, seeds, methods = list(tasks), [int(s) for s in seeds], list(methods)
    for t in tasks:
        if t not in ALL_TASKS:
            raise ConfigError(f"unknown task {t!r}; known: {', '.join(ALL_TASKS)}")
    for m in methods:
        if m not in EXPERIMENT_METHODS:
            raise ConfigError(f"unknown method {m!r}; known: {', '.join(EXPERIMENT_METHODS)}")
    # a bad --executor or --arch fails before any work
    executor = make_executor(executor, workers, arch, deterministic)
    epochs = epochs or prof.epochs
    ace = ace or AceConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    task_dir = str(prof.ensure_tasks())
    settings = _settings_dict(prof, epochs, ace, samplings or prof.samplings, gradient_cost_ratio, evaluation,
                              deterministic)
    record = {"task_dir": task_dir, "tasks": tasks, "seeds": seeds, "methods": methods,
              "held_out_seeds": sorted(int(s) for s in held_out), "git": git_state(), **settings,
              "sessions": _sessions(out)}
    (out / "experiment.json").write_text(json.dumps(record, indent=1))
    t0 = time.perf_counter()
    # seeds before methods: an interrupted experiment leaves whole seed-by-seed comparisons
    specs = [RunSpec(t, m, s) for t in tasks for s in seeds for m in methods]
    pending = [s for s in specs if not is_finished(s, out, settings)]
    if any(method_row(m, EXPERIMENT_METHODS).needs_causal_map for m in methods) and pending:
        # one job per distinct map, on as many workers as there are (the runs wait for all of them)
        for _ in executor.map(maps_job, [(task_dir, group, str(out), settings, methods)
                                         for group in map_groups(task_dir, tasks, ace)]):
            pass
    with tqdm(total=len(specs), initial=len(specs) - len(pending), desc="runs", unit="run",
              disable=not progress) as bar:
        if batch == 1:
            results = executor.map(run_one, [(task_dir, s, str(out), settings) for s in pending])
        else:
            results = (r for group in executor.map(run_group, [(task_dir, g, str(out), settings)
                                                              for g in lockstep_groups(pending, batch)])
                       for r in group)
        for result in results:
            bar.set_postfix_str(f"{'/'.join(map(str, result['spec']))}: {result['best_loss_m'] * 1e3:.2f} mm")
            bar.update()
    # what this invocation cost in wall time, maps included (the comparison's cost, measured: §9)
    record["sessions"].append({"commit": record["git"]["commit"], "runs": len(pending),
                               "workers": workers, "wall_time_s": round(time.perf_counter() - t0, 1)})
    (out / "experiment.json").write_text(json.dumps(record, indent=1))
    return pending


def _sessions(out: Path) -> list[dict]:
    """The finished invocations an experiment folder has recorded so far (none for a new one)."""
    try:
        return list(json.loads((out / "experiment.json").read_text()).get("sessions", []))
    except (OSError, json.JSONDecodeError):
        return []


def lockstep_groups(specs: list[RunSpec], batch: int) -> list[list[RunSpec]]:
    """``specs`` as groups of at most ``batch`` seeds of one task and method, in their order."""
    by_run: dict[tuple[str, str], list[RunSpec]] = {}
    for s in specs:
        by_run.setdefault((s.task, s.method), []).append(s)
    return [runs[i : i + batch] for runs in by_run.values() for i in range(0, len(runs), batch)]
