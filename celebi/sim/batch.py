"""How many environments a simulator holds, asked the same way everywhere (no Taichi)."""

from __future__ import annotations


def batch_size(sim) -> int:
    """The environments ``sim`` runs together: a `Simulator`'s ``n_envs``, 1 for a simulator-like
    stand-in without one (the tests' analytic simulators, which run one environment)."""
    return int(getattr(sim, "n_envs", 1))
