"""The vertical section through a whole cell's centre (docs/model.md §8; µm, Pa): per
element of the row on the y ≥ 0 side of the plane y = 0, its x–z face, the cell-average
largest principal Cauchy stress σ1 and, for fiber models, the networks' mean Δα with
the fibers projected on the section's x–z plane (as the paper's Δα is measured in its
section).  For two cells the plane holds both centres, and the top element at x = 0 is
midway between them.

Everything is gathered to rank 0 in the input (Gmsh) cell order, so it does not depend
on the partition.
"""

from __future__ import annotations

import numpy as np

from fenicsfiber.analysis.maps import face_quads
from fenicsfiber.analysis.stress import StressSampler, max_principal
from fenicsfiber.analysis.traction import KPA_TO_PA, _gather

#: The section plane's axes: x along the cells' line, z up.
SECTION_AXES = (0, 2)


def section_cells(gel) -> tuple[np.ndarray, np.ndarray]:
    """This rank's owned elements with a face on y = 0 from the y ≥ 0 side, and their
    corners (n, 8, 3)."""
    domain = gel.mesh
    owned = domain.topology.index_map(3).size_local
    corners = domain.geometry.x[domain.geometry.dofmaps[0][:owned]]
    tol = 1e-6 * max(gel.geometry.lateral_size, gel.geometry.thickness)
    on_plane = np.abs(corners[:, :, 1].min(axis=1)) <= tol
    cells = np.nonzero(on_plane)[0].astype(np.int32)
    return cells, corners[cells]


def _delta_alpha(material, cells: np.ndarray) -> np.ndarray:
    """The mean Δα (x–z projection) of each of ``cells``' Gauss-point networks."""
    from fenicsfiber.analysis.microstructure import point_measures

    per_cell = material.model.points // len(material.cells)
    where = np.searchsorted(material.cells, cells)
    points = (where[:, None] * per_cell + np.arange(per_cell)).ravel()
    F = material.deformation_gradient()
    _, delta, _ = point_measures(material, F, points, SECTION_AXES)
    return delta.reshape(len(cells), per_cell).mean(axis=1)


def cell_section(gel, problem, fibers: bool) -> dict | None:
    """The section's ``quads`` (n, 4, 2) µm, ``s1_Pa`` (n,) and, with ``fibers``,
    ``delta_alpha`` (n,): rank 0's (None elsewhere); collective."""
    cells, corners = section_cells(gel)
    sampler = StressSampler(problem, cells)
    fields = {"quads": face_quads(corners, SECTION_AXES),
              "s1_Pa": max_principal(sampler.cell_average(sampler.gauss())) * KPA_TO_PA}
    if fibers:
        fields["delta_alpha"] = _delta_alpha(problem.material, cells)
    domain = gel.mesh
    order = _gather(domain.comm, np.asarray(domain.topology.original_cell_index[cells], np.int64))
    # the widths spelled out: a rank may hold no element of the section
    gathered = {key: _gather(domain.comm, value.reshape(len(cells), int(np.prod(value.shape[1:]))))
                for key, value in fields.items()}
    if domain.comm.rank != 0:
        return None
    sort = np.argsort(order)
    return {key: value[sort].reshape(-1, *fields[key].shape[1:]) for key, value in gathered.items()}


def midway(section: dict, thickness: float) -> dict:
    """σ1 and Δα of the top elements at x = 0, the plane midway between two cells."""
    quads = section["quads"]
    tol = 1e-6 * thickness
    at = (np.abs(quads[:, :, 0]).min(axis=1) <= tol) & (quads[:, :, 1].max(axis=1) >= thickness - tol)
    out = {"midway_s1_Pa": float(section["s1_Pa"][at].mean())}
    if "delta_alpha" in section:
        out["midway_delta_alpha"] = float(section["delta_alpha"][at].mean())
    return out
