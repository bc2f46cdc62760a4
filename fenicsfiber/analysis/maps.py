"""What a traction run saves for the report's maps and network views (µm, Pa, nN).

``cell_maps`` gathers, per cell of the gel, its corner coordinates and displacements
(undeformed, µm), the cell-average maximum principal stress (Pa) and, for fiber models,
the cell's mean α and Δα: ``maps.npz`` beside the metrics (Figs 3, 4 and 7 of the paper).
``TrackedNetworks`` follows the networks at the paper's two locations of Figs 8–9 over the
load steps: ``networks.npz``.  Both are gathered to rank 0 and ordered by the input
(Gmsh) cell index, so they do not depend on the partition.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from fenicsfiber import jit
from fenicsfiber.analysis.stress import max_principal
from fenicsfiber.analysis.traction import KPA_TO_PA, _gather

#: The paper's networks of Figs 8–9, as (x µm, depth below the top surface µm): A outside
#: the FA under the inner region of the cell, B just inside the FA's inner boundary
#: (x = 9 µm). The paper gives no coordinates; these are read off its figures.
LOCATIONS = {"A": (6.0, 1.0), "B": (9.3, 0.3)}


def face_quads(corners: np.ndarray, plane: tuple[int, int]) -> np.ndarray:
    """Each hexahedron's face lowest in the axis not in ``plane``, as a quadrilateral in
    the ``plane``'s coordinates (n, 4, 2), counter-clockwise: a map's cells on a section."""
    normal = ({0, 1, 2} - set(plane)).pop()
    low = np.argsort(corners[:, :, normal], axis=1, kind="stable")[:, :4]
    quad = np.take_along_axis(corners[:, :, list(plane)], low[:, :, None], axis=1)
    centre = quad.mean(axis=1, keepdims=True)
    angle = np.arctan2(quad[:, :, 1] - centre[:, :, 1], quad[:, :, 0] - centre[:, :, 0])
    return np.take_along_axis(quad, np.argsort(angle, axis=1)[:, :, None], axis=1)


def cell_maps(gel_mesh, u, cell_stress=None, alpha=None, delta_alpha=None) -> dict | None:
    """Per cell (rank 0; None elsewhere): ``corners`` (n, 8, 3) and ``corner_u`` (n, 8, 3)
    in µm, ``s1_Pa`` (n,) from the cell-average Cauchy stress (kPa) if given, ``alpha`` and
    ``delta_alpha`` (n,) if given."""
    domain = gel_mesh.mesh
    V = u.function_space
    n = domain.topology.index_map(3).size_local
    dofs = V.dofmap.list[:n]
    fields = {"corners": V.tabulate_dof_coordinates()[dofs],
              "corner_u": u.x.array.reshape(-1, 3)[dofs]}
    if cell_stress is not None:
        fields["s1_Pa"] = max_principal(cell_stress) * KPA_TO_PA
    if alpha is not None:
        fields["alpha"], fields["delta_alpha"] = alpha, delta_alpha
    original = np.asarray(domain.topology.original_cell_index[:n], np.int64)
    order = _gather(domain.comm, original)
    gathered = {key: _gather(domain.comm, value.reshape(n, -1)) for key, value in fields.items()}
    if domain.comm.rank != 0:
        return None
    sort = np.argsort(order)
    return {key: value[sort].reshape(-1, *fields[key].shape[1:]) for key, value in gathered.items()}


class TrackedNetworks:
    """The networks at ``locations`` (name → (x, depth) µm; nearest Gauss point in x and y),
    recorded at every converged load step on the rank that owns them."""

    def __init__(self, gel_mesh, material, locations=LOCATIONS):
        import ufl

        domain = gel_mesh.mesh
        self.comm, self.material = domain.comm, material
        X = jit.expression(ufl.SpatialCoordinate(domain), material.points).eval(domain, material.cells).reshape(-1, 3)
        self.points, self.frames = {}, {}
        for name, (x, depth) in locations.items():
            target = np.array([x, gel_mesh.geometry.thickness - depth])
            d = np.linalg.norm(X[:, :2] - target, axis=1)
            local = int(np.argmin(d)) if len(d) else -1
            best = self.comm.allreduce((float(d[local]) if local >= 0 else np.inf, self.comm.rank), op=MPI.MINLOC)
            if best[1] == self.comm.rank:
                self.points[name] = (local, X[local])
                self.frames[name] = []

    def record(self, load_factor: float) -> None:
        """Store the tracked networks' node positions at the committed state."""
        if not self.points:
            return
        from fenicsfiber.networks.model import deformed_positions

        F = self.material.deformation_gradient()
        for name, (p, _) in self.points.items():
            self.frames[name].append((load_factor, deformed_positions(self.material.model, p, F[p])))

    def gathered(self) -> dict | None:
        """Flat arrays for ``np.savez`` (rank 0; None elsewhere): per location ``<name>_reference``,
        ``_fibers``, ``_boundary`` (node mask), ``_point`` (µm), ``_loads``, ``_frames`` (steps, nodes, 3; RVE units), with
        ``EfAf`` (nN) and ``B``."""
        model = self.material.model
        mine = {}
        for name, (p, where) in self.points.items():
            net = model.library.networks[model.network_of_point[p]]
            loads, frames = zip(*self.frames[name]) if self.frames[name] else ((), ())
            mine.update({f"{name}_reference": net.nodes, f"{name}_fibers": net.fibers, f"{name}_boundary": net.boundary,
                         f"{name}_point": where,
                         f"{name}_loads": np.array(loads), f"{name}_frames": np.array(frames)})
        parts = self.comm.gather(mine, root=0)
        if self.comm.rank != 0:
            return None
        out = {"EfAf": model.fibers.EfAf, "B": model.fibers.B}
        for part in parts:
            out.update(part)
        return out
