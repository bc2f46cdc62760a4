"""Exponential fiber law (Billiar & Sacks), MODEL.md §3.  Forces in nN.

F_f = (Ef Af / B)(exp(B E) − 1), E = (λ² − 1)/2, λ = l/L; the same law in
compression.  dF_f/dλ = Ef Af λ exp(B E).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from fenicsfiber.errors import SceneError
from fenicsfiber.validation import require_positive


@dataclasses.dataclass(frozen=True)
class FiberParameters:
    """Ef·Af (nN), nonlinearity B (> 0), fiber volume fraction φ and fiber radius (µm).

    The physical RVE side is a = sqrt(L̂ Af / φ) with L̂ the network's total
    nondimensional fiber length and Af = π r²."""

    EfAf: float
    B: float
    volume_fraction: float
    fiber_radius: float

    def __post_init__(self):
        require_positive("fibers.EfAf", self.EfAf)
        require_positive("fibers.B", self.B)
        require_positive("fibers.volume_fraction", self.volume_fraction)
        if self.volume_fraction >= 1.0:
            raise SceneError(f"fibers.volume_fraction must lie in (0, 1), got {self.volume_fraction}")
        require_positive("fibers.fiber_radius", self.fiber_radius)

    @property
    def fiber_area(self) -> float:
        return math.pi * self.fiber_radius**2

    def rve_side(self, total_length: float) -> float:
        """Physical side a (µm) of a network of total nondimensional length L̂."""
        return math.sqrt(total_length * self.fiber_area / self.volume_fraction)


def fiber_force(stretch, EfAf: float, B: float):
    """Axial fiber force (nN) at stretch λ = l/L; positive in tension."""
    stretch = np.asarray(stretch, dtype=float)
    green = 0.5 * (stretch**2 - 1.0)
    return EfAf / B * np.expm1(B * green)


def fiber_stiffness(stretch, EfAf: float, B: float):
    """dF_f/dλ (nN)."""
    stretch = np.asarray(stretch, dtype=float)
    return EfAf * stretch * np.exp(0.5 * B * (stretch**2 - 1.0))
