"""Short optimisation runs of every method, recorded so that a change to the optimiser's code can be
checked bit for bit (tests/optim/test_recorded_runs.py): the tiny profile's excavate-1 and level-1,
seed 1, a budget of 3 gradient epochs (CMA-ES: the 12 forward rollouts it buys at the cost ratio 4,
Θ0 in its first generation of 8 and a last one of 4, all told), on a deterministic
float64 simulator (one CPU thread, compiled as the suite compiles float64:
``TI_ADVANCED_OPTIMIZATION=0``), the causal map estimated on the same simulator.

Float64 runs agree bit for bit on one kind of CPU only (Taichi's LLVM compiles for the host; another
CPU rounds differently, and the granular flow carries the difference on), so the file holds one
**variant** per kind of CPU (tests/sim/single_env_reference.py says the same of the simulator's), and
the runs must equal one of them bit for bit. Record again (only when a change of the results is
intended, and say so in the commit): ``.venv/bin/python -m tests.optim.recorded_runs [METHOD ...]``
(every variant replaced by this machine's; the methods named: only their entries are recorded
again, the others kept); on a new kind of CPU, with the results unchanged, ``... --add`` adds its variant.
"""

from __future__ import annotations

import json
from pathlib import Path

from celebi.causal.ace import AceConfig

TINY = Path(__file__).parents[1] / "experiments" / "tiny" / "tiny.toml"
RECORDED = Path(__file__).with_name("data") / "recorded_runs.json"
TASKS = ("excavate-1", "level-1")
SEED = 1
EPOCHS = 3  # the budget, in gradient epochs, of every method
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
            records = optimise(task, method, SEED, sim, RunSettings(epochs=EPOCHS),
                               causal_map=cmap if method.startswith("causal") else None)
            out[name][method] = [{"loss": float(r.loss_m).hex(), "theta": [float(t).hex() for t in r.theta],
                                  "rollouts": r.rollouts} for r in records]
    return out


def variants() -> list[dict]:
    """The recorded variants ({cpu, runs}), one per kind of CPU (module docstring)."""
    return json.loads(RECORDED.read_text())["variants"]


if __name__ == "__main__":
    import os
    import sys
    import tempfile

    from tests.host import cpu_name

    os.environ.setdefault("TI_ADVANCED_OPTIMIZATION", "0")  # the suite's float64 build (tests/conftest.py)

    add = "--add" in sys.argv[1:]
    methods = [a for a in sys.argv[1:] if a != "--add"] or None
    with tempfile.TemporaryDirectory() as d:
        now = run_all(Path(d), methods)
    if methods:  # only these methods' entries change (in this machine's variant)
        mine = next((v["runs"] for v in variants() if v["cpu"] == cpu_name()), None)
        if mine is None:
            sys.exit(f"no recorded variant for this CPU ({cpu_name()!r}) to change some methods of: record "
                     "every method first (python -m tests.optim.recorded_runs --add)")
        now = {t: mine[t] | now[t] for t in mine}
    kept = variants() if add else []
    RECORDED.write_text(json.dumps({"variants": [*kept, {"cpu": cpu_name(), "runs": now}]}, indent=1) + "\n")
    print(f"wrote {RECORDED}")
