"""The optimiser's results do not change with its code's shape: one short run per method (every
method of the table, on an excavation and a levelling task) gives bit for bit the per-epoch losses
and Θs recorded before (tests/optim/recorded_runs.py, deterministic float64, one variant per kind
of CPU)."""

import pytest

from tests.optim.recorded_runs import TASKS, run_all, variants


@pytest.mark.slow
def test_every_method_repeats_its_recorded_run_bit_for_bit(tmp_path):
    """Bit for bit the runs of one of the kinds of CPU recorded (tests/optim/recorded_runs.py)."""
    from celebi.optim import METHODS
    from tests.host import cpu_name

    recorded = variants()
    for v in recorded:
        runs = v["runs"]
        assert set(runs) == set(TASKS) and all(set(runs[t]) == set(METHODS) for t in TASKS), v["cpu"]
    now = run_all(tmp_path)
    closest = max(recorded, key=lambda v: sum(now[t][m] == v["runs"][t][m] for t in TASKS for m in METHODS))
    for task in TASKS:
        for method in METHODS:
            assert now[task][method] == closest["runs"][task][method], (
                task, method, f"recorded on {closest['cpu']!r}; this CPU: {cpu_name()!r} — a new kind of CPU "
                "with the results unchanged is added by python -m tests.optim.recorded_runs --add")
