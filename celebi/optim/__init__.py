"""Optimisers of skill parameters Θ ∈ [−1, 1]^n: one ask-and-tell object per method of the comparison
(`celebi.optim.methods`), on Eq. 2's RMSprop, the causal guidance, and CMA-ES."""

from celebi.optim.methods import (
    COMPARISON,
    GRADIENT_METHODS,
    METHODS,
    CausalGuide,
    Evaluation,
    Method,
    Optimiser,
    Step,
    make_optimiser,
    method,
)
from celebi.optim.rmsprop import RMSprop

__all__ = ["COMPARISON", "GRADIENT_METHODS", "METHODS", "CausalGuide", "Evaluation", "Method", "Optimiser",
           "RMSprop", "Step", "make_optimiser", "method"]
