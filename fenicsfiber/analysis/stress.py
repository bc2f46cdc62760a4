"""Cauchy stress at Gauss points, per cell (DG0) and at nodes as Abaqus reports it (kPa).

Nodal stress: each hexahedron's 2×2×2 Gauss-point values are extrapolated to its
eight nodes with the trilinear field through those points (the inverse of the Q1
shape functions at the Gauss points), then averaged over the elements that share
the node.  With selectively reduced integration the volumetric stress U'(J)·I is
taken at the element centre, as the solver integrates it.
"""

from __future__ import annotations

import basix
import numpy as np
from dolfinx import fem
from dolfinx.la import InsertMode

from fenicsfiber import jit
from fenicsfiber.problem.hyperelastic import FULL_DEGREE


def max_principal(sigma: np.ndarray) -> np.ndarray:
    """Largest eigenvalue of each symmetric 3×3 tensor in ``sigma[..., 3, 3]``."""
    sym = 0.5 * (sigma + np.swapaxes(sigma, -1, -2))
    return np.linalg.eigvalsh(sym)[..., -1]


class StressSampler:
    """Evaluates the problem's Cauchy stress on the cells this rank owns, or on ``cells``
    of them."""

    def __init__(self, problem, cells: np.ndarray | None = None):
        self.problem = problem
        domain = problem.domain
        self.points, _ = basix.make_quadrature(basix.CellType.hexahedron, FULL_DEGREE)
        owned = domain.topology.index_map(3).size_local
        self._owned = owned
        self.cells = np.arange(owned, dtype=np.int32) if cells is None else np.asarray(cells, np.int32)
        q1 = basix.create_element(basix.ElementFamily.P, basix.CellType.hexahedron, 1)
        shape_at_gauss = q1.tabulate(0, self.points)[0, :, :, 0]  # (points, nodes)
        self._extrapolate = np.linalg.inv(shape_at_gauss)
        # stresses supplied at the Gauss points, and / or a UFL energy (a fiber model's matrix)
        self._supplied = problem.supplied_at_points
        self._full = self._reduced = None
        if problem.energy_full is None:
            return
        centre = np.full((1, 3), 0.5)
        sigma_full, sigma_reduced = problem.cauchy_stress_parts()
        reduced_at = centre if problem.parameters["volumetric_integration"] == "reduced" else self.points
        self._full = jit.expression(sigma_full, self.points)
        self._reduced = jit.expression(sigma_reduced, reduced_at)
        self._reduced_points = len(reduced_at)

    def gauss(self) -> np.ndarray:
        """σ at the Gauss points: array (the sampler's cells, 8, 3, 3)."""
        n = len(self.cells)
        sigma = np.zeros((n, len(self.points), 3, 3))
        if self._supplied:  # supplied at every owned cell's points
            sigma += self.problem.material.cauchy_gauss().reshape(self._owned, -1, 3, 3)[self.cells]
        if self._full is not None:
            # the shape spelled out: a rank may hold none of the sampler's cells
            sigma += self._full.eval(self.problem.domain, self.cells).reshape(sigma.shape)
            reduced = self._reduced.eval(self.problem.domain, self.cells)
            sigma += reduced.reshape(n, self._reduced_points, 3, 3)  # one point broadcasts
        return sigma

    def cell_average(self, gauss: np.ndarray) -> np.ndarray:
        return gauss.mean(axis=1)

    def nodal(self, gauss: np.ndarray) -> np.ndarray:
        """Extrapolated, element-averaged nodal σ on this rank's P1 dofs (owned + ghost)."""
        V = self.problem.V
        dofmap = V.dofmap.list[self.cells]
        nodal_per_cell = np.einsum("ng,cgij->cnij", self._extrapolate, gauss)
        space = fem.functionspace(self.problem.domain, ("Lagrange", 1, (3, 3)))
        total, count = fem.Function(space), fem.Function(fem.functionspace(self.problem.domain, ("Lagrange", 1)))
        np.add.at(total.x.array.reshape(-1, 9), dofmap.ravel(), nodal_per_cell.reshape(-1, 9))
        np.add.at(count.x.array, dofmap.ravel(), 1.0)
        for f in (total, count):
            f.x.scatter_reverse(InsertMode.add)
            f.x.scatter_forward()
        return (total.x.array.reshape(-1, 9) / count.x.array[:, None]).reshape(-1, 3, 3)
