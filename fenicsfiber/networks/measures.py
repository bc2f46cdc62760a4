"""Network measures: orientation tensors, alignment α, fiber forces (docs/model.md §3, §4)."""

from __future__ import annotations

import numpy as np

from fenicsfiber.networks.fiber_law import fiber_force


def orientation_tensor(nodes, fibers) -> np.ndarray:
    """3D length-weighted orientation tensor Ω = Σ l n⊗n / Σ l."""
    d = nodes[fibers[:, 1]] - nodes[fibers[:, 0]]
    lengths = np.linalg.norm(d, axis=1)
    # Σ l (d/l)⊗(d/l) = Σ d⊗d / l
    return np.einsum("fi,fj->ij", d, d / lengths[:, None]) / lengths.sum()


def orientation_tensor_2d(nodes, fibers, axes=(0, 1)) -> np.ndarray:
    """Length-weighted orientation tensor of the fibers' projections (2×2) on the plane of
    ``axes`` (x–y by default)."""
    d = (nodes[fibers[:, 1]] - nodes[fibers[:, 0]])[:, list(axes)]
    lengths = np.linalg.norm(d, axis=1)
    keep = lengths > 0
    d, lengths = d[keep], lengths[keep]
    return np.einsum("fi,fj->ij", d, d / lengths[:, None]) / lengths.sum()


def alignment_2d(nodes, fibers) -> tuple[float, np.ndarray]:
    """Strength of alignment α = 1 − λ_min/λ_max of the x–y projected tensor, and the
    principal direction (unit 2-vector)."""
    values, vectors = np.linalg.eigh(orientation_tensor_2d(nodes, fibers))
    return float(1.0 - values[0] / values[1]), vectors[:, 1]


def fiber_forces(reference, deformed, fibers, EfAf: float, B: float) -> np.ndarray:
    """Each fiber's force (nN, tension > 0) at the deformed positions."""
    L = np.linalg.norm(reference[fibers[:, 1]] - reference[fibers[:, 0]], axis=1)
    l = np.linalg.norm(deformed[fibers[:, 1]] - deformed[fibers[:, 0]], axis=1)
    return fiber_force(l / L, EfAf, B)


def fiber_force_statistics(reference, deformed, fibers, EfAf: float, B: float) -> dict:
    """Fractions of fibers in tension/compression and force mean, SD, max, min (nN)."""
    T = fiber_forces(reference, deformed, fibers, EfAf, B)
    return {"tension_fraction": float(np.mean(T > 0)), "compression_fraction": float(np.mean(T < 0)),
            "force_mean": float(T.mean()), "force_sd": float(T.std()),
            "force_max": float(T.max()), "force_min": float(T.min())}


def microstructure(reference, deformed, fibers, EfAf: float, B: float) -> dict:
    """α, Δα against the unloaded network, 2D principal direction, fiber-force statistics."""
    alpha0, _ = alignment_2d(reference, fibers)
    alpha, direction = alignment_2d(deformed, fibers)
    return {"alpha": alpha, "delta_alpha": alpha - alpha0, "direction": direction.tolist(),
            **fiber_force_statistics(reference, deformed, fibers, EfAf, B)}
