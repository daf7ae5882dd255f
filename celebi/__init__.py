"""Celebi: causality-guided soil excavation and levelling with a differentiable granular simulator."""

__version__ = "0.1.0"
