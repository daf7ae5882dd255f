"""CMA-ES (the `cma` package) on Θ ∈ [−1, 1]^n: the strategy the ``cma-es`` method asks and tells.

The black-box method a practitioner would otherwise pick: no gradient, no causal model, the
package's own defaults (population 4 + 3 ln n, bound handling by `cma`'s BoundTransform).
The only choices made here: σ0 = 0.5, a quarter of the box's width (the package's advice is a
quarter to a fifth of the range), and (in `celebi.optim.methods.CMAESOptimiser`) a budget counted
in rollouts like the gradient methods' epochs, so the comparison is at equal rollouts.
"""

from __future__ import annotations

import cma
import numpy as np


def strategy(theta0: np.ndarray, seed: int, sigma0: float = 0.5,
             popsize: int | None = None) -> cma.CMAEvolutionStrategy:
    """`cma`'s strategy from Θ0, seeded (``seed`` + 1: cma treats seed 0 as "random")."""
    options = {"bounds": [-1.0, 1.0], "seed": int(seed) + 1, "verbose": -9}
    if popsize is not None:
        options["popsize"] = int(popsize)
    return cma.CMAEvolutionStrategy(np.asarray(theta0, float).tolist(), sigma0, options)
