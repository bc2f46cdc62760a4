"""Element distortion of a displacement state: det F at the 2×2×2 Gauss points and the
centre (the reduced rule's point) of every owned hexahedron (collective).

Used by HyperelasticProblem twice: its Newton step is halved while it would invert an
element, and a load path that cannot go on names its most compressed element.
"""

from __future__ import annotations

import basix
import numpy as np
import ufl
from dolfinx import fem, mesh as dmesh
from mpi4py import MPI

from fenicsfiber import jit

#: det F below which a failure message calls the element crushed (a mesh-distortion limit).
CRUSHED_J = 0.25


class VolumeChange:
    """det F of a trial displacement in the space V (µm)."""

    def __init__(self, V, quadrature_degree: int):
        self.domain = V.mesh
        self.cells = np.arange(self.domain.topology.index_map(3).size_local, dtype=np.int32)
        gauss, _ = basix.make_quadrature(basix.CellType.hexahedron, quadrature_degree)
        self.trial = fem.Function(V)
        self._det = jit.expression(ufl.det(ufl.Identity(3) + ufl.grad(self.trial)),
                                   np.vstack([gauss, [[0.5, 0.5, 0.5]]]))

    def set_trial(self, x, step=None) -> None:
        """The trial state: the vector x, or x − step."""
        x.copy(self.trial.x.petsc_vec)
        if step is not None:
            self.trial.x.petsc_vec.axpy(-1.0, step)
        self.trial.x.scatter_forward()

    def worst(self) -> tuple[float, str]:
        """(min det F of the trial state, that value and where its cell is, as text)."""
        det = self._det.eval(self.domain, self.cells).reshape(len(self.cells), -1)
        comm = self.domain.comm
        local = (float(det.min()), comm.rank) if det.size else (np.inf, comm.rank)
        worst, rank = comm.allreduce(local, op=MPI.MIN)
        where = None
        if comm.rank == rank:
            cell = int(np.argmin(det.min(axis=1)))
            centre = dmesh.compute_midpoints(self.domain, 3, np.array([cell], np.int32))[0]
            where = (f"min det F = {worst:.3g} in the cell centred at "
                     f"({centre[0]:.3g}, {centre[1]:.3g}, {centre[2]:.3g}) µm")
        return worst, comm.bcast(where, root=rank)

    def describe(self) -> str:
        """The trial state's most compressed element, and whether it is crushed: where a load
        path that cannot go on usually ends, with point loads crushing the elements they act on."""
        worst, text = self.worst()
        if worst < CRUSHED_J:
            text += (f": elements crushed below {CRUSHED_J:g} of their volume, near the limit of this mesh "
                     "under concentrated (nodal) loads rather than of the solver's tolerances")
        return text
