"""Fiber-model microstructure outputs (docs/model.md §4): α, Δα, alignment direction per
cell, Δα over the top elements, the depth of Δα > 0.1, FA fiber-force statistics.

Per Gauss point the network's deformed x–y orientation tensor gives α = 1 − λmin/λmax
and Δα = α − α0; a cell reports the mean of its points' α and Δα, and the principal
direction of their mean orientation tensor.
"""

from __future__ import annotations

import numpy as np

from fenicsfiber.analysis.traction import _gather, fa_cells, top_cells


def point_measures(material, F, points=None, axes=(0, 1)):
    """Per Gauss point (of ``points``, the material's indices; all by default): α, Δα and
    the deformed 2D orientation tensor of the fibers projected on the plane of ``axes``."""
    from fenicsfiber.networks.measures import orientation_tensor_2d
    from fenicsfiber.networks.model import deformed_positions

    model = material.model
    lib = model.library
    points = range(model.points) if points is None else points
    n = len(points)
    alpha, delta, omega = np.empty(n), np.empty(n), np.empty((n, 2, 2))
    for k, p in enumerate(points):
        net = lib.networks[model.network_of_point[p]]
        x = deformed_positions(model, p, F[p])
        w0 = np.linalg.eigvalsh(orientation_tensor_2d(net.nodes, net.fibers, axes))
        omega[k] = orientation_tensor_2d(x, net.fibers, axes)
        w = np.linalg.eigvalsh(omega[k])
        alpha[k] = 1.0 - w[0] / w[1]
        delta[k] = alpha[k] - (1.0 - w0[0] / w0[1])
    return alpha, delta, omega


def force_statistics(material, F, points) -> list[dict]:
    """Fiber-force statistics of the networks at the given Gauss points."""
    from fenicsfiber.networks.measures import fiber_force_statistics
    from fenicsfiber.networks.model import deformed_positions

    model = material.model
    out = []
    for p in points:
        net = model.library.networks[model.network_of_point[p]]
        x = deformed_positions(model, p, F[p])
        out.append(fiber_force_statistics(net.nodes, x, net.fibers, model.fibers.EfAf, model.fibers.B))
    return out


def cell_measures(material, F):
    """Per owned cell: mean α, mean Δα and the unit principal direction (x, y, 0)."""
    alpha, delta, omega = point_measures(material, F)
    ncells = len(material.cells)
    per = alpha.reshape(ncells, -1), delta.reshape(ncells, -1), omega.reshape(ncells, -1, 2, 2).mean(axis=1)
    _, vectors = np.linalg.eigh(per[2])
    direction = np.zeros((ncells, 3))
    direction[:, :2] = vectors[:, :, 1]
    return per[0].mean(axis=1), per[1].mean(axis=1), direction


def microstructure_metrics(gel_mesh, material, F, threshold: float = 0.1) -> tuple[dict, tuple]:
    """Metrics dict (same on every rank) and the per-cell (α, Δα, direction) arrays."""
    domain = gel_mesh.mesh
    g = gel_mesh.geometry
    alpha, delta, direction = cell_measures(material, F)
    centres = domain.geometry.x[domain.geometry.dofmaps[0][material.cells]].mean(axis=1)
    points = F.shape[0] // len(material.cells)
    fa_forces = force_statistics(material, F, [c * points + q for c in fa_cells(gel_mesh) for q in range(points)])
    on_top = np.isin(material.cells, top_cells(gel_mesh))
    data = _gather(domain.comm, np.column_stack([centres, delta, alpha, on_top]))
    fa = domain.comm.gather(fa_forces, root=0)
    result = None
    if domain.comm.rank == 0:
        x, y, d, a = data[:, 0], data[:, 1], data[:, 3], data[:, 4]
        depth = g.thickness - y
        # the top row: cells with a face on the top surface (on the local layout's unstructured
        # part a flat top cell can have its centre nearer the top than the refined row's)
        band = (data[:, 5] > 0.5) & (x <= g.fa_end)
        fa = [s for part in fa for s in part]
        result = {
            "delta_alpha_top_elements_to_fa_end": float(d[band].mean()),
            "alpha_top_elements_to_fa_end": float(a[band].mean()),
            "top_elements_counted": int(band.sum()),
            "depth_delta_alpha_above_threshold_um": float(depth[d > threshold].max()) if np.any(d > threshold) else 0.0,
            "delta_alpha_threshold": threshold,
            "fa_networks": len(fa),
        }
        for key in ("tension_fraction", "compression_fraction", "force_mean", "force_sd", "force_max", "force_min"):
            result[f"fa_fiber_{key}"] = float(np.mean([s[key] for s in fa])) if fa else None
    return domain.comm.bcast(result, root=0), (alpha, delta, direction)
