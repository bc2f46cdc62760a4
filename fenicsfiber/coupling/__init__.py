"""Coupling of microscale network kernels to the DOLFINx macro problem at quadrature points."""

from fenicsfiber.coupling.network_stress import NetworkStress
from fenicsfiber.networks.placement import network_assignment

__all__ = ["NetworkStress", "network_assignment"]
