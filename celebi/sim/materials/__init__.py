"""Constitutive models: Taichi functions for the plastic return map and the Kirchhoff stress."""

from celebi.sim.materials.sand import drucker_prager_alpha, hencky_kirchhoff_stress, sand_projection

__all__ = ["drucker_prager_alpha", "hencky_kirchhoff_stress", "sand_projection"]
