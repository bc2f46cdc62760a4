"""Coupling of microscale models (fiber networks, or any ``MicroscaleModel``) to the
DOLFINx macro problem at quadrature points."""

from fenicsfiber.coupling.microscale_stress import (GaussPoints, MicroscaleStress, RestartableMicroscaleStress,
                                                     gauss_points, plug_in)
from fenicsfiber.coupling.network_stress import NetworkStress
from fenicsfiber.networks.placement import network_assignment

__all__ = ["GaussPoints", "MicroscaleStress", "NetworkStress", "RestartableMicroscaleStress", "gauss_points",
           "network_assignment", "plug_in"]
