"""Values of single-environment runs recorded before the simulator had a batch dimension, so that
B = 1 can be checked to be exactly the simulator it was (float64, one thread: bit for bit).

Recorded in the suite's float64 build (``TI_ADVANCED_OPTIMIZATION=0``, tests/conftest.py), at
commit 268d90f. Float64 results agree bit for bit on one kind of CPU only: Taichi's LLVM compiles for
the host, and another CPU rounds differently (the gradients here differ by ~1e-10 relative between
the two recorded so far). So the file holds one **variant** per kind of CPU, and a run must equal one
of them bit for bit. On a new kind of CPU, with the physics unchanged, add its variant:
``python -m tests.sim.single_env_reference --add``; when the physics is meant to change, record anew
(no ``--add``: every variant replaced by this machine's).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from tests.host import cpu_name

from .conftest import make_sim, tiny_scene

DATA = Path(__file__).parent / "data" / "single_env_reference.json"
STEP = 0.001  # m per control step (0.1 m/s at dt 0.01)


def dig_controls() -> np.ndarray:
    """Free air (about 17 steps, skipped), down into the soil, a push along x, a lift: the tool touches the
    soil late."""
    rows = [[0, 0, -STEP, 0, 0, 0]] * 8 + [[0, 0, -STEP, 0, 0.02, 0]] * 25
    rows += [[STEP, 0, 0, 0, 0, 0]] * 8 + [[0, 0, STEP, 0, 0, 0]] * 4
    return np.array(rows, dtype=float)


def case_scene(sleep: bool):
    solver = {"free_air_skip": True, "free_air_margin_cells": 1.0, "sleep": sleep}
    return tiny_scene(solver=solver, tool={"position": [0.025, 0.02, 0.057]})


def loss_seed(n: int) -> np.ndarray:
    """dL/dx of a fixed loss: the particles' heights, weighted by a pattern over their index."""
    g = np.zeros((n, 3))
    g[:, 2] = 1.0 + 0.5 * np.sin(np.arange(n) * 0.37)
    g[:, 0] = 0.1 * np.cos(np.arange(n) * 0.11)
    return g


def digest(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes()).hexdigest()


def summarise(state, grads, stats) -> dict:
    """Digests of everything a run and its backward return, and a few plain values to read."""
    return {
        "x": digest(state.x),
        "v": digest(state.v),
        "controls": digest(grads.controls),
        "initial_pose": digest(grads.initial_pose),
        "initial_x": digest(grads.initial_x),
        "initial_v": digest(grads.initial_v),
        "material": {k: float(v).hex() for k, v in grads.material.items()},
        "friction": {k: float(v).hex() for k, v in grads.friction.items()},
        "skipped_at": list(stats.skipped_at),
        "simulated_steps": stats.simulated_steps,
        "mean_height": float(state.x[:, 2].mean()),
    }


def run_case(sim, controls: np.ndarray) -> dict:
    sim.reset()
    state = sim.run(controls, requires_grad=True)
    stats = sim.stats
    grads = sim.backward(loss_seed(sim.n_particles))
    return summarise(state, grads, stats)


def record() -> dict:
    out = {}
    for sleep in (False, True):
        sim = make_sim(case_scene(sleep))
        try:
            out[f"sleep={sleep}"] = run_case(sim, dig_controls())
        finally:
            sim.close()
    return out


def variants() -> list[dict]:
    """The recorded variants, one per kind of CPU (module docstring)."""
    return json.loads(DATA.read_text())["variants"]


if __name__ == "__main__":
    import sys

    os.environ.setdefault("TI_ADVANCED_OPTIMIZATION", "0")  # the suite's float64 build
    kept = variants() if "--add" in sys.argv[1:] else []
    DATA.write_text(json.dumps({"variants": [*kept, {"cpu": cpu_name(), **record()}]}, indent=1) + "\n")
    print(f"wrote {DATA}")
