"""Fiber-model microstructure outputs (MODEL.md §4): α, Δα, alignment direction per
cell, Δα over the top elements, the depth of Δα > 0.1, FA fiber-force statistics.

Per Gauss point the network's deformed x–y orientation tensor gives α = 1 − λmin/λmax
and Δα = α − α0; a cell reports the mean of its points' α and Δα, and the principal
direction of their mean orientation tensor.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from fenicsfiber.analysis.traction import _gather, fa_cells


def point_measures(material, F):
    """Per Gauss point: α, Δα, 2D orientation tensor, fiber-force statistics."""
    from fenicsfiber.networks.measures import fiber_force_statistics, orientation_tensor_2d
    from fenicsfiber.networks.model import deformed_positions

    model = material.model
    lib = model.library
    n = model.points
    alpha, delta, omega = np.empty(n), np.empty(n), np.empty((n, 2, 2))
    forces = []
    for p in range(n):
        net = lib.networks[model.network_of_point[p]]
        x = deformed_positions(model, p, F[p])
        w0 = np.linalg.eigvalsh(orientation_tensor_2d(net.nodes, net.fibers))
        omega[p] = orientation_tensor_2d(x, net.fibers)
        w = np.linalg.eigvalsh(omega[p])
        alpha[p] = 1.0 - w[0] / w[1]
        delta[p] = alpha[p] - (1.0 - w0[0] / w0[1])
        forces.append(fiber_force_statistics(net.nodes, x, net.fibers, model.fibers.EfAf, model.fibers.B))
    return alpha, delta, omega, forces


def cell_measures(material, F):
    """Per owned cell: mean α, mean Δα and the unit principal direction (x, y, 0)."""
    alpha, delta, omega, forces = point_measures(material, F)
    ncells = len(material.cells)
    per = alpha.reshape(ncells, -1), delta.reshape(ncells, -1), omega.reshape(ncells, -1, 2, 2).mean(axis=1)
    _, vectors = np.linalg.eigh(per[2])
    direction = np.zeros((ncells, 3))
    direction[:, :2] = vectors[:, :, 1]
    return per[0].mean(axis=1), per[1].mean(axis=1), direction, forces


def microstructure_metrics(gel_mesh, material, F, threshold: float = 0.1) -> tuple[dict, tuple]:
    """Metrics dict (same on every rank) and the per-cell (α, Δα, direction) arrays."""
    domain = gel_mesh.mesh
    g = gel_mesh.geometry
    alpha, delta, direction, forces = cell_measures(material, F)
    centres = domain.geometry.x[domain.geometry.dofmaps[0][material.cells]].mean(axis=1)
    cell_ids = fa_cells(gel_mesh)
    points = F.shape[0] // len(material.cells)
    fa_forces = [forces[c * points + q] for c in cell_ids for q in range(points)]
    data = _gather(domain.comm, np.column_stack([centres, delta]))
    fa = domain.comm.gather(fa_forces, root=0)
    result = None
    if domain.comm.rank == 0:
        x, y, d = data[:, 0], data[:, 1], data[:, 3]
        depth = g.thickness - y
        top_row = depth <= depth.min() + 1e-9
        band = top_row & (x <= g.fa_end)
        fa = [s for part in fa for s in part]
        result = {
            "delta_alpha_top_elements_to_fa_end": float(d[band].mean()),
            "top_elements_counted": int(band.sum()),
            "depth_delta_alpha_above_threshold_um": float(depth[d > threshold].max()) if np.any(d > threshold) else 0.0,
            "delta_alpha_threshold": threshold,
            "fa_networks": len(fa),
        }
        for key in ("tension_fraction", "compression_fraction", "force_mean", "force_sd", "force_max", "force_min"):
            result[f"fa_fiber_{key}"] = float(np.mean([s[key] for s in fa])) if fa else None
    return domain.comm.bcast(result, root=0), (alpha, delta, direction)
