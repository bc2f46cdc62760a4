"""Exponential fiber law (Billiar & Sacks), docs/model.md §3.  Forces in nN.

F_f = (Ef Af / B)(exp(B E) − 1), E = (λ² − 1)/2, λ = l/L; the same law in
compression.  dF_f/dλ = Ef Af λ exp(B E).

The law is written once, as the numba functions ``tension`` and
``tension_and_stiffness`` that the network kernel calls fiber by fiber; ``fiber_force``
and ``fiber_stiffness`` are the same functions over numpy arrays.  exp(B E) − 1 is
``expm1``: exact in its last digits next to the rest length, where F_f is small.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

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


@njit(cache=True)
def tension(stretch: float, EfAf: float, B: float) -> float:
    """Axial fiber force F_f (nN) at stretch λ = l/L; positive in tension."""
    return EfAf / B * math.expm1(0.5 * B * (stretch * stretch - 1.0))


@njit(cache=True)
def tension_and_stiffness(stretch: float, EfAf: float, B: float) -> tuple[float, float]:
    """(F_f, dF_f/dλ) in nN at stretch λ."""
    exponent = 0.5 * B * (stretch * stretch - 1.0)
    return EfAf / B * math.expm1(exponent), EfAf * stretch * math.exp(exponent)


@njit(cache=True)
def _over_array(stretch, EfAf, B, force, stiffness):
    for i in range(stretch.size):
        force[i], stiffness[i] = tension_and_stiffness(stretch[i], EfAf, B)


def _law(stretch, EfAf: float, B: float):
    stretch = np.asarray(stretch, dtype=float)
    flat = np.ascontiguousarray(stretch).ravel()
    force, stiffness = np.empty_like(flat), np.empty_like(flat)
    _over_array(flat, float(EfAf), float(B), force, stiffness)
    if stretch.ndim == 0:
        return float(force[0]), float(stiffness[0])
    return force.reshape(stretch.shape), stiffness.reshape(stretch.shape)


def fiber_force(stretch, EfAf: float, B: float):
    """Axial fiber force (nN) at stretch λ = l/L (an array or a number); positive in tension."""
    return _law(stretch, EfAf, B)[0]


def fiber_stiffness(stretch, EfAf: float, B: float):
    """dF_f/dλ (nN) at stretch λ (an array or a number)."""
    return _law(stretch, EfAf, B)[1]
