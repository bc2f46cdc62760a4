"""Constitutive models (stress in kPa). Continuum models are UFL strain energies."""

from fenicsfiber.materials.continuum import NeoHookean, Yeoh, continuum_material

__all__ = ["NeoHookean", "Yeoh", "continuum_material"]
