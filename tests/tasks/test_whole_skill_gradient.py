"""dL/dΘ through the real chain — skill Jacobian, simulator, height-map VJP, L1 loss — over a whole
skill, against central differences of the same loss, and one descent step.

Both skills on a tiny scene (the `tests/experiments/tiny` profile: dx 2 cm, ~360 particles, 5
substeps) in float64 on one CPU thread, so the differences are exact to rounding. This is the test
that a link-by-link check cannot replace: a forward map that jumps by tiny steps (as it did while
the shovel's distance field had seams) passes every short-horizon check and fails here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from celebi.tasks import expected_rollout, make_simulator, rollout, rollout_with_grad
from celebi.tasks.environment import environment_draws
from celebi.tasks.profiles import load_profile

TINY = Path(__file__).parents[1] / "experiments" / "tiny" / "tiny.toml"
H = 1e-5  # Θ step of the central differences (1e-5 of the range: µm of tool motion)
#: Θ away from rounding jumps of the stage step counts (checked below)
THETA = {"excavate-1": [0.2, -0.4, 0.13, 0.3, -0.2], "level-1": [0.16, -0.28, -0.55, -0.58]}


@pytest.fixture(scope="module", params=sorted(THETA))
def case(request):
    task = load_profile(TINY).task(request.param)
    sim = make_simulator(task, arch="cpu", precision="f64", deterministic=True)
    theta = np.array(THETA[request.param])
    yield task, sim, theta, rollout_with_grad(task, theta, sim=sim)
    sim.close()


def test_reverse_mode_matches_central_differences_for_every_parameter(case):
    task, sim, theta, res = case
    fd = []
    for n in range(len(theta)):
        e = np.eye(len(theta))[n] * H
        up, down = rollout(task, theta + e, sim=sim), rollout(task, theta - e, sim=sim)
        assert up.controls.steps == down.controls.steps == res.controls.steps, "Θ sits on a rounding jump"
        fd.append((up.loss - down.loss) / (2 * H))
    fd = np.array(fd)
    assert np.abs(fd).max() > 1e-4, f"{task.name}: the loss must depend on Θ (differences {fd})"
    np.testing.assert_allclose(res.grad_theta, fd, rtol=0.02, atol=0.02 * np.abs(fd).max(),
                               err_msg=f"{task.name}: reverse mode vs central differences")


def test_a_small_step_against_the_gradient_lowers_the_loss(case):
    task, sim, theta, res = case
    step = 0.01 * res.grad_theta / np.abs(res.grad_theta).max()  # 1 % of the range on the steepest θ
    after = rollout(task, theta - step, sim=sim).loss
    assert after < res.loss, f"{task.name}: loss {res.loss:.6g} → {after:.6g} m along −dL/dΘ"


def test_an_expected_rollout_differentiates_the_loss_of_the_mean_height_map():
    """Over K = 2 environment draws: the mean map is the mean of the draws' maps, its loss is at
    most the mean of their losses (L1 is convex), and dL/dΘ is that loss's slope."""
    task = load_profile(TINY).task("excavate-1")
    sim = make_simulator(task, arch="cpu", precision="f64", deterministic=True)
    theta, envs = np.array(THETA["excavate-1"]), environment_draws(3, 2)
    try:
        res = expected_rollout(task, theta, envs, sim=sim, with_grad=True)
        draws = [rollout(task, theta, sim=sim, env=env) for env in envs]
        np.testing.assert_allclose(res.heights, np.mean([d.heights for d in draws], axis=0), atol=1e-12)
        assert res.loss <= np.mean([d.loss for d in draws]) + 1e-12 and res.samplings == 2
        assert res.floor_m > 0 and res.loss_spread_m > 0
        for n in (0, 2):
            e = np.eye(len(theta))[n] * H
            fd = (expected_rollout(task, theta + e, envs, sim=sim).loss
                  - expected_rollout(task, theta - e, envs, sim=sim).loss) / (2 * H)
            assert abs(res.grad_theta[n] - fd) < 0.02 * max(abs(fd), np.abs(res.grad_theta).max()), (n, fd)
    finally:
        sim.close()
