"""The whole chain on a tiny scene: tasks generated at a profile, a causal map from real
do-interventions, every method lowering the loss, and a resumed experiment that keeps its runs."""

import json
from pathlib import Path

import numpy as np
import pytest

from celebi.causal.ace import AceConfig
from celebi.causal.interventions import causal_map
from celebi.experiments.optimise import METHODS, RunSettings, initial_theta, optimise
from celebi.experiments.report import write_report
from celebi.experiments.runner import ALL_TASKS, RunSpec, map_groups, run_experiment, simulator_for
from celebi.tasks.profiles import load_profile

TINY = Path(__file__).parent / "tiny" / "tiny.toml"
ACE = AceConfig(betas=[-1.0, 0.0, 1.0], samples=2)


@pytest.fixture(scope="module")
def tiny():
    """The tiny profile, its tasks generated into the test run's cache (tests/conftest.py) once for
    every test file that uses them."""
    profile = load_profile(TINY)
    task = profile.task("excavate-1")
    return profile, task, simulator_for(task)


@pytest.fixture(scope="module")
def maps_dir(tmp_path_factory):
    """This file's causal-map cache: the map is estimated once and loaded by the causal methods."""
    return tmp_path_factory.mktemp("maps")


def test_profile_tasks_are_generated_outside_the_package(tiny):
    profile, task, sim = tiny
    assert "tiny-" in str(profile.task_dir()) and task.root == profile.task_dir()
    assert task.target_features().found
    assert sim.n_particles < 600


def test_each_distinct_causal_map_is_one_job_of_its_own(tiny):
    """The maps are estimated before the runs, one job per distinct map so that the workers share
    them: the four excavation tasks start from one state (one map), each levelling task from its own."""
    profile, *_ = tiny
    folder = str(profile.ensure_tasks())
    assert map_groups(folder, ALL_TASKS, ACE) == [list(ALL_TASKS[:4])] + [[t] for t in ALL_TASKS[4:]]
    assert map_groups(folder, ["level-2", "excavate-3"], ACE) == [["level-2"], ["excavate-3"]]


@pytest.mark.slow
def test_causal_map_from_do_interventions_is_cached(tiny, maps_dir):
    profile, task, sim = tiny
    first = causal_map(task, sim=sim, config=ACE, directory=maps_dir, recompute=True, progress=False)
    assert first.rollouts == 5 * 3 * 2
    assert first.estimate.mean.shape == (5, 3, 3)
    # the push distance lengthens the hole: a physical fact the map must carry, whatever its strength
    assert first.polarity[first.params.index("push_dist"), first.feature_index("length_m")] == 1
    again = causal_map(profile.task("excavate-2"), sim=sim, config=ACE, directory=maps_dir, progress=False)
    assert again.key == first.key and again.wall_time_s == first.wall_time_s   # same start state: loaded


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_a_short_optimisation_lowers_the_loss(tiny, maps_dir, method):
    """Five epochs from one of two starts (seed 1, else seed 2) find a Θ below the start's loss: a step
    of fixed size can overshoot from one start and not come back within five epochs (rmsprop-0.1 with
    the smoothed gradient from seed 1 on an AMD EPYC host: 4.10 → 4.50, then 4.17-4.22 mm for eight
    epochs; its run from seed 2: 3.76 → 3.01 mm), so the second start runs only if the first fails."""
    profile, task, sim = tiny
    cmap = None
    if method.startswith("causal"):
        cmap = causal_map(task, sim=sim, config=ACE, directory=maps_dir, progress=False)
    tried = []
    for seed in (1, 2):
        records = optimise(task, method, seed=seed, sim=sim, settings=RunSettings(epochs=5), causal_map=cmap)
        losses = [r.loss_m for r in records]
        np.testing.assert_allclose(records[0].theta, initial_theta(5, seed))   # every method starts at Θ0
        tried.append(losses)
        if min(losses[1:]) < losses[0]:
            break
    assert min(losses[1:]) < losses[0], tried
    if method != "cma-es":
        assert all(r.grad is not None for r in records)
    if method.endswith("+smoothed"):  # one gradient and 2K forward rollouts per epoch
        assert records[-1].rollouts == 5 * (1 + 2 * RunSettings().estimator.directions)


@pytest.mark.slow
def test_a_resumed_experiment_does_not_recompute_finished_runs(tiny, tmp_path):
    out = tmp_path / "exp"
    kw = dict(profile=str(TINY), tasks=["excavate-1"], seeds=[0, 1], methods=["cma-es"], epochs=2,
              progress=False)
    first = run_experiment(out, **kw)
    assert len(first) == 2
    kept = RunSpec("excavate-1", "cma-es", 0).json_path(out)
    stamp = kept.stat().st_mtime_ns
    RunSpec("excavate-1", "cma-es", 1).json_path(out).unlink()
    second = run_experiment(out, **kw)
    assert second == [RunSpec("excavate-1", "cma-es", 1)]
    assert kept.stat().st_mtime_ns == stamp
    assert run_experiment(out, **kw) == []
    # the record a reader audits: the budget spent in full, the method's state, fresh-draw evaluation
    run = json.loads(kept.read_text())
    assert run["records"][-1]["cost_fre"] == 2 * 4.0 and len(run["records"]) == 8   # 2 epochs × ratio 4
    assert run["method_state"]["evaluations_told"] == 8 and run["physics_fingerprint"]
    assert run["evaluation"]["draws"] == 4 and run["evaluation"]["seed"] == 20_000
    experiment = json.loads((out / "experiment.json").read_text())
    assert experiment["held_out_seeds"] == list(range(5, 15)) and experiment["git"]["commit"]
    # each invocation's cost in wall time, kept across resumes: two runs, then one, then none
    assert [s["runs"] for s in experiment["sessions"]] == [2, 1, 0]
    assert all(s["wall_time_s"] >= 0 and s["workers"] == 1 for s in experiment["sessions"])
    summary = write_report(out)
    assert summary["runs"] == 2 and (out / "figures" / "loss_cost.png").is_file()


def test_an_experiment_reruns_its_runs_when_the_optimiser_code_changes(tiny, tmp_path, monkeypatch):
    """A finished run is kept only for the same optimiser and guidance code: an edited rule must
    not be reported with the old rule's results. Made again, the run is the same to the last bit: by
    default each run is on one CPU thread (on a thread pool a rerun drifts by rounding, which an
    optimiser amplifies: docs/optimisation.md §7)."""
    from celebi.experiments import runner

    assert {"guidance.py", "rmsprop.py", "optimise.py", "estimators.py"} <= {
        f.name for f in runner.method_sources()}
    out = tmp_path / "exp"
    kw = dict(profile=str(TINY), tasks=["excavate-1"], seeds=[0], methods=["cma-es"], epochs=1,
              progress=False)
    assert len(run_experiment(out, **kw)) == 1
    assert run_experiment(out, **kw) == []
    first = json.loads(RunSpec("excavate-1", "cma-es", 0).json_path(out).read_text())
    monkeypatch.setattr(runner, "method_fingerprint", lambda: "edited-rule")
    assert run_experiment(out, **kw) == [RunSpec("excavate-1", "cma-es", 0)]
    again = json.loads(RunSpec("excavate-1", "cma-es", 0).json_path(out).read_text())
    assert first["settings"]["deterministic"] and first["runtime"]["cpu_threads"] == 1
    for key in ("loss_m", "theta", "features"):
        assert [r[key] for r in first["records"]] == [r[key] for r in again["records"]], key
    assert first["evaluation"]["final"] == again["evaluation"]["final"]


def test_a_run_is_made_with_the_settings_its_experiment_recorded(tiny, tmp_path, monkeypatch):
    """`run_one` builds its `RunSettings` from the settings recorded when the experiment started (the
    ones a finished run is kept by), not from the defaults of the code that happens to run it."""
    from celebi.errors import ConfigError
    from celebi.experiments import runner

    profile, task, sim = tiny
    settings = runner._settings_dict(profile, 1, ACE, 1)
    settings["run"]["cma_sigma0"] = 0.2
    settings["run"]["estimator"]["directions"] = 3
    seen = []
    real = runner.run_method
    monkeypatch.setattr(runner, "run_method", lambda *a, **k: seen.append(a[4]) or real(*a, **k))
    runner.run_one(str(profile.task_dir()), RunSpec("excavate-1", "cma-es", 0), str(tmp_path), settings)
    (used,) = seen
    assert used.epochs == 1 and used.cma_sigma0 == 0.2 and used.estimator.directions == 3
    assert used.noise == RunSettings().noise
    settings["run"]["estimator"]["directions"] = 99
    with pytest.raises(ConfigError, match="directions"):
        RunSettings.from_dict(1, settings["run"])


@pytest.mark.slow
def test_seeds_run_in_lockstep_as_one_job(tiny, tmp_path):
    """``batch=2``: both seeds of a task and method in one job on one batch simulator (run_group),
    each written as its own complete run; a finished experiment runs nothing more."""
    from celebi.errors import ConfigError
    from celebi.experiments.runner import lockstep_groups

    out = tmp_path / "lockstep"
    kw = dict(profile=str(TINY), tasks=["excavate-1"], seeds=[0, 1], methods=["rmsprop-0.1"], epochs=2,
              progress=False)
    assert len(run_experiment(out, batch=2, **kw)) == 2
    for seed in (0, 1):
        run = json.loads(RunSpec("excavate-1", "rmsprop-0.1", seed).json_path(out).read_text())
        assert run["complete"] and len(run["records"]) == 2 and run["lockstep_runs"] == 2
        assert run["records"][-1]["grad"] is not None
    assert run_experiment(out, batch=2, **kw) == []
    with pytest.raises(ConfigError, match="--batch must be an integer >= 1"):
        run_experiment(out, batch=0, **kw)
    specs = [RunSpec("excavate-1", m, s) for s in range(3) for m in ("causal", "cma-es")]
    assert [[(g.method, g.seed) for g in group] for group in lockstep_groups(specs, 2)] == [
        [("causal", 0), ("causal", 1)], [("causal", 2)], [("cma-es", 0), ("cma-es", 1)], [("cma-es", 2)]]


@pytest.mark.slow
def test_an_ablation_of_causal_guidance_changes_its_one_rule_and_nothing_else(tiny, maps_dir):
    """``causal@gradient-direction`` (an ablation, not a method of the comparison) on a levelling task:
    the same phase, the same parameters moving by the same α as the frozen rule from the same Θ0, but
    every sign is the gradient's; an unknown variant is refused naming the ones there are."""
    import dataclasses

    from celebi.errors import ConfigError
    from celebi.optim.methods import ABLATIONS

    profile = tiny[0]
    task = profile.task("level-1")
    sim = simulator_for(task)  # the module's simulator, or a new one if a test re-initialised Taichi since
    measured = causal_map(task, sim=sim, config=ACE, directory=maps_dir, progress=False)
    # the tiny scene's map is too noisy to call any effect strong: every effect is made strong, with the
    # sign measured (or +), so that the phase rule, not its fallback, steps
    est = measured.estimate
    cmap = dataclasses.replace(measured, estimate=dataclasses.replace(
        est, strong=np.ones_like(est.strong), strength=np.ones_like(est.strength),
        polarity=np.where(est.polarity == 0, 1, est.polarity)))
    settings = RunSettings(epochs=2)
    frozen = optimise(task, "causal", seed=0, sim=sim, settings=settings, causal_map=cmap)
    ablated = optimise(task, "causal@gradient-direction", seed=0, sim=sim, settings=settings, causal_map=cmap)
    assert ablated[0].loss_m == frozen[0].loss_m and ablated[0].phase == frozen[0].phase
    assert ablated[0].lr == frozen[0].lr and any(frozen[0].signs)
    assert all(not any(r.signs) for r in ablated)
    assert ablated[1].theta != frozen[1].theta
    from celebi.experiments.report import style
    from celebi.experiments.runner import _settings_dict, method_ace

    settings = _settings_dict(profile, 1, ACE, 1)
    assert method_ace("causal@ace-samples-9", settings).samples == 9
    assert method_ace("causal@no-hole-goal", settings) == method_ace("causal", settings) == ACE
    assert len({style(m)["color"] for m in ("causal", *ABLATIONS)}) == 1 + len(ABLATIONS)
    with pytest.raises(ConfigError, match="causal@no-hole-goal"):
        run_experiment(Path("unused"), profile=str(TINY), tasks=["level-1"], methods=["causal@nothing"])


def test_a_run_that_raises_names_itself_and_a_config_error_stays_one(tmp_path, monkeypatch):
    """A failure deep in a run reaches the experiment's caller naming the run (task/method/seed);
    bad input keeps its own clear error."""
    from celebi.errors import ConfigError
    from celebi.experiments import runner

    def broken(task_dir, name):
        raise ZeroDivisionError("the scene diverged")

    monkeypatch.setattr(runner, "_task", broken)
    with pytest.raises(runner.RunFailed, match="run excavate-1/cma-es/seed-3 failed: ZeroDivisionError: the"):
        runner.run_one("tasks", RunSpec("excavate-1", "cma-es", 3), str(tmp_path), {"ace": {}})
    with pytest.raises(ConfigError, match="same task and method"):
        runner.run_group("tasks", [RunSpec("excavate-1", "cma-es", 3), RunSpec("level-1", "cma-es", 3)],
                         str(tmp_path), {"ace": {}})
