"""Discrete fiber networks (MODEL.md §3): pure numpy/numba, no DOLFINx import.

Networks live in the nondimensional cube [−0.5, 0.5]³; stresses are scaled to kPa
with the fiber volume fraction and fiber cross-section (``FiberParameters``).
"""

from fenicsfiber.networks.fiber_law import FiberParameters, fiber_force, fiber_stiffness
from fenicsfiber.networks.network import Network, load_library, save_library

__all__ = ["FiberParameters", "fiber_force", "fiber_stiffness", "Network", "load_library", "save_library"]
