"""The quantities a cell can hold at a set point (docs/model.md §7; µm, nN, Pa).

Each is a scalar g(u, λ) of the displacement u and the load factor λ (the cell force in
nN, the FA traction's distribution fixed), with its exact directional derivative
g'(u, λ)[w, μ] = ∇_u g · w + ∂_λ g μ, which the bordered Newton step of
``set_point.SetPointProblem`` needs (collective, like every method here):

- ``FADisplacement``: ū_FA = (1/N) Σ_n ‖u_n‖ over the N FA nodes (µm), the paper's ū_FA;
- ``CellWork``: the work of the cell's force along the load path, ∫ λ f·du with f the
  traction of 1 nN (nN·µm), trapezoidal over the converged load steps: exact for a
  linear response, second order in the load step otherwise;
- ``FAPrincipalStress``: the mean largest principal Cauchy stress over the Gauss points
  of the FA's elements (Pa), the metrics' ``fa_principal_stress_gauss_mean_Pa``.

``at_rest(w)`` is the leading term near the unloaded state: g(λ w) = at_rest(w) λ^degree
+ o(λ^degree), with w the linear response to λ = 1; the first load step starts there.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from fenicsfiber import jit
from fenicsfiber.analysis.stress import StressSampler, max_principal
from fenicsfiber.errors import SceneError
from fenicsfiber.problem.protocols import StressIncrements

KPA_TO_PA = 1e3


@runtime_checkable
class SetPoint(Protocol):
    """A quantity the cell holds: what ``SetPointProblem`` needs of it."""

    name: str
    unit: str
    degree: int  # g ∝ λ^degree at small load

    def value(self, u: PETSc.Vec, load: float) -> float: ...

    def derivative(self, u: PETSc.Vec, load: float, w: PETSc.Vec, dload: float) -> float: ...

    def at_rest(self, w: PETSc.Vec) -> float: ...

    def commit(self, u: PETSc.Vec, load: float) -> None:
        """The state after a converged load step (a path integral moves on from it)."""

    def state(self) -> dict:
        """What ``commit`` has accumulated (a checkpoint keeps it)."""

    def restore(self, state: dict) -> None: ...


class _Stateless:
    """A set point of the current state alone: nothing to commit or keep."""

    def commit(self, u, load) -> None:
        pass

    def state(self) -> dict:
        return {}

    def restore(self, state) -> None:
        pass


def _owned(vec: PETSc.Vec, owned: int) -> np.ndarray:
    return vec.array_r[:owned]


class FADisplacement(_Stateless):
    """ū_FA (µm): the mean ``|u|`` over the FA nodes ``blocks`` (this rank's owned node
    indices), each counted with its ``weights`` (1 by default; ½ on a reduced model's
    symmetry plane, where the full block holds the node once, not twice)."""

    name, unit, degree = "fa_displacement", "µm", 1

    def __init__(self, comm, blocks: np.ndarray, bs: int = 3, weights: np.ndarray | None = None):
        self.comm = comm
        self.dofs = (blocks[:, None] * bs + np.arange(bs)).ravel()
        self.weights = np.ones(len(blocks)) if weights is None else np.asarray(weights, float)
        self.count = comm.allreduce(float(self.weights.sum()), op=MPI.SUM)
        self.bs = bs

    def _nodes(self, vec) -> np.ndarray:
        return vec.array_r[self.dofs].reshape(-1, self.bs)

    def _mean(self, local: np.ndarray) -> float:
        return self.comm.allreduce(float(self.weights @ local), op=MPI.SUM) / self.count

    def value(self, u, load) -> float:
        return self._mean(np.linalg.norm(self._nodes(u), axis=1))

    def derivative(self, u, load, w, dload) -> float:
        un, wn = self._nodes(u), self._nodes(w)
        size = np.linalg.norm(un, axis=1)
        moved = size > 0.0
        rate = np.linalg.norm(wn, axis=1)  # one-sided where a node has not moved
        rate[moved] = np.einsum("ni,ni->n", un[moved], wn[moved]) / size[moved]
        return self._mean(rate)

    def at_rest(self, w) -> float:
        return self.value(w, 0.0)


class CellWork:
    """The work (nN·µm) of the force λ f (``traction``: the FA's nodal forces of 1 nN)
    along the load path, trapezoidal from the last committed state (module docstring)."""

    name, unit, degree = "work", "nN·µm", 2

    def __init__(self, comm, traction: PETSc.Vec, owned: int, copies: float = 1.0):
        self.comm, self.traction, self.owned, self.copies = comm, traction, owned, float(copies)
        self.work = self.load = self.stroke = 0.0  # at the last commit: W, λ, f·u

    @classmethod
    def of(cls, problem, copies: float = 1.0) -> "CellWork":
        """The work of ``problem``'s point loads, scaled by its load factor, on a model
        that is 1/``copies`` of the whole (a symmetric quarter: 4)."""
        V = problem.V
        return cls(problem.domain.comm, problem.traction_vector(),
                   V.dofmap.index_map.size_local * V.dofmap.index_map_bs, copies)

    def _stroke(self, vec) -> float:
        """f·u of the whole: the displacement work-conjugate to λ (µm)."""
        local = float(_owned(self.traction, self.owned) @ _owned(vec, self.owned))
        return self.copies * self.comm.allreduce(local, op=MPI.SUM)

    def value(self, u, load) -> float:
        return self.work + 0.5 * (self.load + load) * (self._stroke(u) - self.stroke)

    def derivative(self, u, load, w, dload) -> float:
        return 0.5 * (self.load + load) * self._stroke(w) + 0.5 * (self._stroke(u) - self.stroke) * dload

    def at_rest(self, w) -> float:
        return 0.5 * self._stroke(w)

    def commit(self, u, load) -> None:
        self.work, self.stroke, self.load = self.value(u, load), self._stroke(u), load

    def state(self) -> dict:
        return {"work": self.work, "load": self.load, "stroke": self.stroke}

    def restore(self, state) -> None:
        self.work, self.load, self.stroke = state["work"], state["load"], state["stroke"]


class FAPrincipalStress(_Stateless):
    """The mean largest principal Cauchy stress (Pa) over the Gauss points of ``cells``
    (this rank's owned FA elements), whichever material supplies it: a UFL energy, a
    quadrature-point stress or both (``problem``'s).  dσ along w is compiled once, the
    supplied part from its stored tangent dP/dF (``MicroscaleStress.cauchy_forms``)."""

    name, unit, degree = "fa_stress", "Pa", 1

    def __init__(self, problem, cells: np.ndarray):
        self.problem, self.cells = problem, cells
        self.sampler = StressSampler(problem, cells)
        comm = problem.domain.comm
        self.comm = comm
        self.count = comm.allreduce(len(cells), op=MPI.SUM) * len(self.sampler.points)
        self.w = fem.Function(problem.V)
        F = ufl.Identity(3) + ufl.grad(problem.u)
        dF = ufl.grad(self.w)
        gauss, centre = self.sampler.points, np.full((1, 3), 0.5)
        increments = []  # (dσ expression, points it is evaluated at)
        if problem.supplied_at_points:
            if not isinstance(problem.material, StressIncrements):
                raise SceneError(f"loading.set_point = 'fa_stress' needs a material whose stress change is known "
                                 f"(StressIncrements); {type(problem.material).__name__} is none")
            increments.append((problem.material.cauchy_forms(F, dF)[1], gauss))
        if problem.energy_full is not None:
            full, reduced = problem.cauchy_stress_parts()
            reduced_at = centre if problem.parameters["volumetric_integration"] == "reduced" else gauss
            increments += [(ufl.derivative(full, problem.u, self.w), gauss),
                           (ufl.derivative(reduced, problem.u, self.w), reduced_at)]
        self._increments = [(jit.expression(expr, points), len(points)) for expr, points in increments]

    def _mean(self, values: np.ndarray) -> float:
        return self.comm.allreduce(float(values.sum()), op=MPI.SUM) / self.count * KPA_TO_PA

    def value(self, u, load) -> float:
        return self._mean(max_principal(self.sampler.gauss()))

    @staticmethod
    def _symmetric(sigma):
        return 0.5 * (sigma + np.swapaxes(sigma, -1, -2))

    def _increment(self, w) -> np.ndarray:
        """dσ along w at the FA cells' Gauss points (kPa/µm·µm)."""
        self.w.x.array[:len(w.array_r)] = w.array_r
        self.w.x.scatter_forward()
        n = len(self.cells)
        total = np.zeros((n, len(self.sampler.points), 3, 3))
        for expression, points in self._increments:
            total += expression.eval(self.problem.domain, self.cells).reshape(n, points, 3, 3)
        return total

    def derivative(self, u, load, w, dload) -> float:
        n = np.linalg.eigh(self._symmetric(self.sampler.gauss()))[1][..., -1]
        # a simple largest eigenvalue: dσ1 = n·dσ·n (at rest all three coincide: the largest of dσ's)
        d_sigma = self._symmetric(self._increment(w))
        return self._mean(np.einsum("cpi,cpij,cpj->cp", n, d_sigma, n))

    def at_rest(self, w) -> float:
        return self._mean(max_principal(self._increment(w)))


def set_point_on_gel(name: str, problem, gel) -> SetPoint:
    """The set point ``name`` (``scenes.loadings.SET_POINTS``) of a traction ``problem`` on
    ``gel`` (a GelMesh), with the FA nodes and elements the metrics read."""
    from fenicsfiber.analysis.traction import fa_cells
    from fenicsfiber.problem.loads import owned_blocks

    comm, V = problem.domain.comm, problem.V
    if name == "fa_displacement":
        return FADisplacement(comm, owned_blocks(V, gel.top_fa_marker()), V.dofmap.index_map_bs)
    if name == "work":
        return CellWork.of(problem)
    if name == "fa_stress":
        return FAPrincipalStress(problem, fa_cells(gel))
    raise SceneError(f"loading.set_point must be one of 'fa_displacement', 'work', 'fa_stress', got {name!r}")
