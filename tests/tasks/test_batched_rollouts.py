"""Rollouts in batches (`make_simulator(n_envs=B)`): `expected_rollout`, `rollout_many` and
`read_starts` on a batch simulator give what they give one draw at a time, to rounding (float64,
one thread), gradients included — the K draws of an expected rollout with their gradient in one
batch (one pass) or in several (two passes), and a list of Θ, each from its own draw."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from celebi.tasks import Task, default_batch_size, expected_rollout, make_simulator, rollout_many
from celebi.tasks.environment import environment_draws
from celebi.tasks.profiles import load_profile
from celebi.tasks.rollout import read_starts

pytestmark = pytest.mark.slow
TINY = Path(__file__).parents[1] / "experiments" / "tiny" / "tiny.toml"
RUNTIME = dict(arch="cpu", precision="f64", deterministic=True)


@pytest.fixture(scope="module")
def task():
    return Task.load(load_profile(TINY).ensure_tasks() / "excavate-1.toml")


@pytest.fixture(scope="module")
def sims(task):
    made = {B: make_simulator(task, n_envs=B, **RUNTIME) for B in (1, 4)}  # (each size compiles once)
    yield made
    for sim in made.values():
        sim.close()


def assert_same_result(got, want) -> None:
    np.testing.assert_allclose(got.heights, want.heights, rtol=0, atol=1e-9)
    assert got.loss == pytest.approx(want.loss, rel=1e-7, abs=1e-12)
    np.testing.assert_allclose(got.sample_losses, want.sample_losses, rtol=1e-7, atol=1e-12)
    if want.grad_theta is not None:
        np.testing.assert_allclose(got.grad_theta, want.grad_theta, rtol=1e-6,
                                   atol=1e-8 * np.abs(want.grad_theta).max())
    assert got.samplings == want.samplings
    assert got.floor_m == (None if want.floor_m is None else pytest.approx(want.floor_m, rel=1e-6))


@pytest.mark.parametrize("K", [3, 5], ids=["one-pass", "two-passes"])
def test_an_expected_rollout_with_its_gradient_in_batches_is_the_one_draw_at_a_time(task, sims, K):
    """Three draws in a batch of 4 run and reverse together; five run forward in two batches, then
    again with the tape, in two batches."""
    theta, draws = np.array([0.3, -0.2, 0.1, 0.0, 0.2]), environment_draws(0, K)
    want = expected_rollout(task, theta, draws, sim=sims[1], with_grad=True)
    got = expected_rollout(task, theta, draws, sim=sims[4], with_grad=True)
    assert_same_result(got, want)
    assert got.untaped_forwards == (0 if K <= 4 else K) and want.untaped_forwards == K


def test_many_thetas_each_from_its_own_draw_in_batches(task, sims):
    """Five Θ on a batch of 4 (the last batch holds one), with gradients, against one at a time."""
    rng = np.random.default_rng(0)
    thetas = rng.uniform(-0.5, 0.5, (5, task.skill.n_params))
    draws = environment_draws(1, 5)
    seen = []
    got = rollout_many(task, thetas, draws, sim=sims[4], with_grad=True,
                       on_result=lambda i, r: seen.append(i))
    want = rollout_many(task, thetas, draws, sim=sims[1], with_grad=True)
    assert seen == [0, 1, 2, 3, 4]
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g.theta, w.theta)
        assert_same_result(g, w)


def test_start_soils_are_read_in_batches(task, sims):
    draws = environment_draws(2, 3)
    np.testing.assert_allclose(read_starts(task, sims[4], draws), read_starts(task, sims[1], draws),
                               rtol=0, atol=1e-9)


def test_the_default_batch_holds_the_rollouts_within_a_particle_budget():
    assert default_batch_size(1, 1440) == 1
    assert default_batch_size(3, 1440) == 4
    assert default_batch_size(75, 1440) == 8      # at most MAX_BATCH
    assert default_batch_size(75, 5776) == 2      # about 12,000 particles in all
    assert default_batch_size(75, 50_000) == 1


def test_a_causal_maps_interventions_in_batches_are_the_one_at_a_time(task, sims):
    """The do-interventions of a map (5 parameters × 3 β × 2 soils = 30 rollouts) on a batch of 4."""
    from celebi.causal.ace import AceConfig
    from celebi.causal.interventions import sample_interventions
    from celebi.tasks.environment import EnvironmentNoise

    config, reference = AceConfig(betas=[-1.0, 0.0, 1.0], samples=2), np.zeros(task.skill.n_params)
    got = sample_interventions(task, sims[4], config, reference, EnvironmentNoise(), progress=False)
    want = sample_interventions(task, sims[1], config, reference, EnvironmentNoise(), progress=False)
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-10)


def test_gradchecks_central_differences_in_batches_are_the_one_at_a_time(task, sims):
    from celebi.tasks.gradcheck import check_gradient

    theta = np.array([0.2, 0.1, -0.1, 0.0, 0.3])
    got = check_gradient(task, theta, eps=(0.05,), sim=sims[4])
    want = check_gradient(task, theta, eps=(0.05,), sim=sims[1])
    np.testing.assert_allclose(got.finite_differences[0.05], want.finite_differences[0.05], rtol=1e-6,
                               atol=1e-9)
    np.testing.assert_allclose(got.analytic, want.analytic, rtol=1e-6, atol=1e-9)


def test_cma_es_asks_a_batch_of_its_generation_at_a_time_and_learns_the_same(task, sims):
    """CMA-ES at a budget of 1 gradient epoch (4 rollouts: one generation) on a batch of 4: the same
    candidates and, to rounding, the same losses as one rollout at a time."""
    from celebi.experiments.optimise import RunSettings, run_method

    settings = RunSettings(epochs=1)
    got = run_method(task, "cma-es", 3, sims[4], settings)
    want = run_method(task, "cma-es", 3, sims[1], settings)
    assert len(got.records) == len(want.records) == sims[4].n_envs
    for g, w in zip(got.records, want.records, strict=True):
        np.testing.assert_allclose(g.theta, w.theta, rtol=1e-9, atol=1e-12)
        assert g.loss_m == pytest.approx(w.loss_m, rel=1e-7, abs=1e-12)
    assert got.optimiser.state() == want.optimiser.state()


def test_a_gradient_epoch_whose_draws_fit_one_batch_is_charged_no_untaped_forwards(task, sims):
    """One RMSprop epoch of three draws: one at a time it runs them forward, then on the tape (the
    budget's unit, 3 · 4 + 3 FRE, spent exactly); on a batch of 4 in one taped pass, 3 FRE less."""
    from celebi.experiments.budget import budget
    from celebi.experiments.optimise import RunSettings, run_method

    settings = RunSettings(epochs=1, samplings=3)
    (got,) = run_method(task, "rmsprop-0.1", 0, sims[4], settings).records
    (want,) = run_method(task, "rmsprop-0.1", 0, sims[1], settings).records
    assert want.cost_fre == budget(1, 3, settings.gradient_cost_ratio) == 3 * 4.0 + 3
    assert got.cost_fre == 3 * 4.0 and (want.rollouts, got.rollouts) == (6, 3)
    assert got.loss_m == pytest.approx(want.loss_m, rel=1e-7, abs=1e-12)


def test_the_smoothed_estimators_probes_in_batches_are_the_one_at_a_time(task, sims):
    from celebi.tasks.estimators import GradientEstimator, estimate_gradient

    estimator, theta = GradientEstimator(method="smoothed"), np.array([0.1, -0.2, 0.3, 0.0, 0.1])
    got = estimate_gradient(task, theta, sims[4], estimator, np.random.default_rng(5))
    want = estimate_gradient(task, theta, sims[1], estimator, np.random.default_rng(5))
    np.testing.assert_allclose(got.grad, want.grad, rtol=1e-6, atol=1e-9)
    assert got.forward_rollouts == want.forward_rollouts


@pytest.mark.parametrize("method", ["rmsprop-0.1", "cma-es"])
def test_runs_of_several_seeds_in_lockstep_are_the_runs_alone(task, sims, method):
    """Three seeds of a method (2 epochs of RMSprop; CMA-ES's 4 rollouts of 1 epoch's budget), in
    lockstep on a batch of 4, against each run alone on one environment: the same Θ, losses and
    gradients, epoch by epoch, to rounding."""
    from celebi.experiments.optimise import RunSettings, run_method, run_methods

    settings, seeds = RunSettings(epochs=1 if method == "cma-es" else 2), [0, 1, 2]
    seen = []
    got = run_methods(task, method, seeds, sims[4], settings, on_epoch=lambda i, rec: seen.append(i))
    assert sorted(set(seen)) == [0, 1, 2]
    for run, seed in zip(got, seeds, strict=True):
        want = run_method(task, method, seed, sims[1], settings)
        assert len(run.records) == len(want.records)
        for g, w in zip(run.records, want.records, strict=True):
            np.testing.assert_allclose(g.theta, w.theta, rtol=1e-7, atol=1e-10)
            assert g.loss_m == pytest.approx(w.loss_m, rel=1e-7, abs=1e-12)
            if w.grad is not None:
                np.testing.assert_allclose(g.grad, w.grad, rtol=1e-6, atol=1e-9 * np.abs(w.grad).max())
            assert g.cost_fre == w.cost_fre


def test_a_reading_to_a_floor_names_what_it_cannot_read(task, sims):
    """`rollout_to_floor`'s bad requests name their field and its range before anything rolls out."""
    from celebi.errors import ConfigError
    from celebi.tasks.reading import rollout_to_floor

    theta, start = np.zeros(task.skill.n_params), (lambda k: task.initial_particles)
    for kw, message in (
        ({"samplings": 4, "max_samplings": 3, "max_floor_m": 3.5e-4}, r"max_samplings = 3 must lie in \["),
        ({"samplings": 0, "max_samplings": 3, "max_floor_m": 3.5e-4}, r"samplings = 0 must be at"),
        ({"samplings": 2, "max_samplings": 3, "max_floor_m": 0.0}, r"max_floor_m = 0.0 must be"),
    ):
        with pytest.raises(ConfigError, match=message):
            rollout_to_floor(task, theta, sims[4], start, **kw)
    with pytest.raises(ConfigError, match=r"tool_poses must have shape"):
        rollout_to_floor(task, theta, sims[4], start, samplings=2, max_samplings=2, max_floor_m=3.5e-4,
                         tool_poses=np.eye(4))
