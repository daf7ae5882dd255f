"""Short optimisation runs of every method, recorded so that a change to the optimiser's code can be
checked bit for bit (tests/optim/test_recorded_runs.py): the tiny profile's excavate-1 and level-1,
seed 1, 3 epochs (CMA-ES 12: its first generation told, the next asked), on a deterministic
float64 simulator (one CPU thread, compiled as the suite compiles float64:
``TI_ADVANCED_OPTIMIZATION=0``), the causal map estimated on the same simulator.

Record again (only when a change of the results is intended, and say so in the commit):
``.venv/bin/python -m tests.optim.recorded_runs``.
"""

from __future__ import annotations

import json
from pathlib import Path

from celebi.causal.ace import AceConfig

TINY = Path(__file__).parents[1] / "experiments" / "tiny" / "tiny.toml"
RECORDED = Path(__file__).with_name("data") / "recorded_runs.json"
TASKS = ("excavate-1", "level-1")
SEED = 1
EPOCHS = {"cma-es": 12}  # every other method: 3
ACE = AceConfig(betas=[-1.0, 0.0, 1.0], samples=2)


def deterministic_simulator(task):
    from celebi.tasks import make_simulator

    return make_simulator(task, arch="cpu", precision="f64", deterministic=True)


def run_all(maps_dir: Path, methods=None) -> dict:
    """{task: {method: [{loss, theta} per epoch as float.hex]}} of the short runs."""
    from celebi.causal.interventions import causal_map
    from celebi.experiments.optimise import METHODS, RunSettings, optimise
    from celebi.tasks.profiles import load_profile

    profile = load_profile(TINY)
    out: dict = {}
    for name in TASKS:
        task = profile.task(name)
        sim = deterministic_simulator(task)
        cmap = causal_map(task, sim=sim, config=ACE, directory=maps_dir, progress=False)
        out[name] = {}
        for method in methods or METHODS:
            records = optimise(task, method, SEED, sim, RunSettings(epochs=EPOCHS.get(method, 3)),
                               causal_map=cmap if method.startswith("causal") else None)
            out[name][method] = [{"loss": float(r.loss_m).hex(), "theta": [float(t).hex() for t in r.theta],
                                  "rollouts": r.rollouts} for r in records]
    return out


if __name__ == "__main__":
    import os
    import tempfile

    os.environ.setdefault("TI_ADVANCED_OPTIMIZATION", "0")  # the suite's float64 build (tests/conftest.py)

    with tempfile.TemporaryDirectory() as d:
        RECORDED.write_text(json.dumps(run_all(Path(d)), indent=1) + "\n")
    print(f"wrote {RECORDED}")
