"""CMA-ES spends the comparison's budget and learns from every rollout of it, Θ0 first (issue 30)."""

import numpy as np
import pytest

from celebi.errors import ConfigError
from celebi.experiments.budget import cma_evaluations, epoch_cost
from celebi.optim.methods import Evaluation, generation_sizes, make_optimiser


def test_generations_are_sized_so_that_every_rollout_is_told():
    assert generation_sizes(80, 8, 4) == [8] * 10
    assert generation_sizes(12, 8, 4) == [8, 4]       # a remainder of μ or more: its own generation
    assert generation_sizes(10, 8, 4) == [10]         # fewer than μ: joins the last full one


def test_cma_es_learns_from_every_rollout_of_its_budget_theta0_first():
    theta0 = np.array([0.5, -0.3, 0.2])
    opt = make_optimiser("cma-es", theta0, seed=3, evaluations=12)
    for i in range(12):
        (theta,) = opt.ask(1)
        if i == 0:
            np.testing.assert_array_equal(theta, theta0)   # every method's first rollout: Θ0
        opt.tell([Evaluation(theta, float(np.sum((theta - 0.1) ** 2)))])
    state = opt.state()
    assert state["evaluations_told"] == 12 and state["evaluations_untold"] == 0
    assert state["generations_told"] == 2
    with pytest.raises(ConfigError, match="more than its 12 evaluations"):
        opt.ask(1)


def test_the_budget_is_the_gradient_methods_cost_in_forward_rollouts():
    assert cma_evaluations(20, 1, 4.0) == 80            # 20 gradient epochs at 4 FRE each
    assert epoch_cost(True, 2, 4.0) == 2 * 4.0 + 2       # K > 1: the K draws run forward first
    assert epoch_cost(True, 2, 4.0, 2) == 2 * 4.0 + 2    # ... as the rollout reports (untaped_forwards)
    assert epoch_cost(True, 2, 4.0, 0) == 2 * 4.0        # one batch held them with their tapes
    assert epoch_cost(True, 2, 4.0, 2 + 8) == 2 * 4.0 + 10  # and the smoothed estimator's 2·2·2 probes
    assert epoch_cost(False, 2, 4.0) == epoch_cost(False, 2, 4.0, 0) == 2
    assert cma_evaluations(20, 2, 4.0) == 100
    with pytest.raises(ConfigError, match="gradient_cost_ratio must lie in"):
        epoch_cost(True, 1, 0.5)
