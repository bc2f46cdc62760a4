"""Independent closed forms the network tests check the kernel against (numpy): the
fibers' nodal forces, the volume-averaged (boundary-sum) stress and dσ/dF.  Test
oracles, not package code: the kernel computes these its own way."""

import numpy as np

from fenicsfiber.networks.fiber_law import fiber_force


def boundary_forces(reference, deformed, fibers, EfAf: float, B: float) -> np.ndarray:
    """Force (nN) the fibers exert on each node at the deformed positions, (n, 3)."""
    L = np.linalg.norm(reference[fibers[:, 1]] - reference[fibers[:, 0]], axis=1)
    d = deformed[fibers[:, 1]] - deformed[fibers[:, 0]]
    l = np.linalg.norm(d, axis=1)
    t = fiber_force(l / L, EfAf, B)[:, None] * d / l[:, None]  # pulls node 0 towards node 1 in tension
    force = np.zeros_like(deformed)
    np.add.at(force, fibers[:, 0], t)
    np.add.at(force, fibers[:, 1], -t)
    return force


def volume_averaged_stress(deformed, nodal_force, boundary, J: float, rve_side: float) -> np.ndarray:
    """σ_ij = (1/(J a²)) Σ_b x_i^b f_j^b (kPa) with f the force on the network's boundary
    nodes from outside, i.e. minus the fibers' pull on them; a is the physical side (µm).

    Lengths are nondimensional (x̂ = x/a, forces in nN) so σ = Σ x̂ f / (J a³ / a)."""
    external = -nodal_force[boundary]
    return np.einsum("bi,bj->ij", deformed[boundary], external) / (J * rve_side**2)


def cauchy_tangent(tau, dtau, F):
    """dσ/dF for σ = τ / J:  dσ/dF = (dτ/dF − τ ⊗ F⁻ᵀ) / J."""
    J = np.linalg.det(F)
    Finv_T = np.swapaxes(np.linalg.inv(F), -1, -2)
    return (dtau - np.einsum("nij,nkl->nijkl", tau, Finv_T)) / J[:, None, None, None, None]
