"""The optimiser's results do not change with its code's shape: one short run per method (every
method of the table, on an excavation and a levelling task) gives bit for bit the per-epoch losses
and Θs recorded before (tests/optim/recorded_runs.py, deterministic float64)."""

import json

import pytest

from tests.optim.recorded_runs import RECORDED, TASKS, run_all


@pytest.fixture(scope="module")
def recorded() -> dict:
    return json.loads(RECORDED.read_text())


@pytest.mark.slow
def test_every_method_repeats_its_recorded_run_bit_for_bit(recorded, tmp_path):
    from celebi.optim import METHODS

    assert set(recorded) == set(TASKS) and all(set(recorded[t]) == set(METHODS) for t in TASKS)
    now = run_all(tmp_path)
    for task in TASKS:
        for method in METHODS:
            assert now[task][method] == recorded[task][method], (task, method)
