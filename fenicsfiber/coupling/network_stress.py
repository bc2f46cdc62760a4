"""Fiber networks at the quadrature points of a DOLFINx problem (kPa, µm).

The macro deformation gradient F = I + ∇u is evaluated at the 2×2×2 Gauss points of
each owned hexahedron with one compiled ``fem.Expression``; the network kernel turns
it into the first Piola–Kirchhoff stress P = τ F⁻ᵀ and dP/dF (static condensation),
written into quadrature-space functions that the residual ∫ P : ∇v dx and Jacobian
∫ (dP/dF : ∇δu) : ∇v dx use.  ``update()`` runs once per Newton iterate, inside the
SNES residual callback (again at an unchanged u it is free).  The neo-Hookean matrix
term is a UFL energy that HyperelasticProblem adds with the scene's volumetric rule
(``matrix``); it is not part of these quadrature functions.

Macro balance solved: div σ = 0 with σ the volume-averaged network stress plus the
matrix term; the boundary correction term of volume averaging is neglected, as is
usual with affine RVE boundaries (MODEL.md §3).
"""

from __future__ import annotations

import dataclasses
import logging
import time

import basix
import basix.ufl
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from fenicsfiber.networks.placement import network_assignment
from fenicsfiber.problem.hyperelastic import FULL_DEGREE

_log = logging.getLogger(__name__)

#: A failed load step's retries converge the growth networks' stress this much tighter
#: (TighteningMaterial).  Measured at h = 200 µm, the first step (λ 0.2) with stress_rtol
#: 1e-4: the noise-limited state was a saddle of the macro energy in 2 of 6 runs of the same
#: scene (one eigenvalue below −1e-3 of the tangent's diagonal; once rejected, cut back, and
#: rejected again at λ 0.1), in neither of 2 runs at 1e-6.
TIGHTEN_FACTOR = 1e-2


class NetworkStress:
    """Stress supplier for HyperelasticProblem (a ``QuadraturePointMaterial``): one
    network per Gauss point.

    ``matrix`` is a NeoHookean (kPa) that the problem adds at the macro scale, or None."""

    def __init__(self, domain, library, fibers, matrix=None, options=None, seed: int = 0,
                 placement: str = "cell"):
        from fenicsfiber.networks.model import NetworkModel

        self.domain = domain
        self.points, _ = basix.make_quadrature(basix.CellType.hexahedron, FULL_DEGREE)
        npts = len(self.points)
        self.cells = np.arange(domain.topology.index_map(3).size_local, dtype=np.int32)
        original = np.asarray(domain.topology.original_cell_index)[self.cells]
        where = None  # the Gauss points' positions, for the "position" rule only
        if placement == "position":
            where = fem.Expression(ufl.SpatialCoordinate(domain), self.points).eval(domain, self.cells)
        ids = network_assignment(placement, original, npts, len(library.networks), seed, where)
        # the partition-independent key of each point (checkpoints)
        self.point_keys = (np.asarray(original, np.int64)[:, None] * npts + np.arange(npts)).ravel()
        self.model = NetworkModel(library, fibers, ids, options)
        self.matrix = matrix
        cell = domain.basix_cell()
        self._P = fem.Function(fem.functionspace(
            domain, basix.ufl.quadrature_element(cell, value_shape=(3, 3), degree=FULL_DEGREE)))
        self._dP = fem.Function(fem.functionspace(
            domain, basix.ufl.quadrature_element(cell, value_shape=(3, 3, 3, 3), degree=FULL_DEGREE)))
        self._slots = self._P.function_space.dofmap.list[self.cells].ravel()
        self.failures = []
        self.last_report = None
        self._regularised = []  # per committed step: networks equilibrated only with the fallback tether
        self._at_saddle = []  # per committed step: networks the saddle escapes left at a saddle
        self._saddle_escapes = 0  # over the committed steps: saddles the network solver left
        self._seconds = np.zeros(3)  # this rank's time in: F expression, network kernel, everything in update
        self.evaluations = 0
        # network Newton iterations per point, summed over the evaluations: where the kernel's
        # time goes, point by point (the cost field of benchmarks/weak_scaling.py)
        self.point_iterations = np.zeros(self.model.points, np.int64)
        self._iterations_before = 0  # all points' iterations before a restart (on one rank)
        self._solves = np.zeros(2, np.int64)  # this rank's point evaluations: solved, linearised
        self._exact = False  # every network solved (the exact pass; SolverOptions.skip_tol)
        # the points linearised during this Newton solve, chosen at its first update and then
        # kept, so that the residual stays a smooth function of u within the solve
        self._linearise = None
        self._linearised_last = False  # the last update linearised some point (on some rank)
        self._evaluated_F = None  # F of the last update (the micro state is a function of it)
        self._stuck = np.zeros(0, np.int64)  # slots of the networks left at a saddle, last update
        self._exact_stuck = None  # their exact tangent while the saddle test reads the other
        self._evaluated_ok = False
        self._scene_options = None  # the scene's solver options while tightened (TighteningMaterial)

    # --- forms ---------------------------------------------------------------
    def forms(self, u, v, du):
        self._F = fem.Expression(ufl.Identity(3) + ufl.grad(u), self.points)
        dx = ufl.Measure("dx", domain=self.domain, metadata={"quadrature_degree": FULL_DEGREE})
        i, j, k, l = ufl.indices(4)
        residual = ufl.inner(self._P, ufl.grad(v)) * dx
        tangent = ufl.as_tensor(self._dP[i, j, k, l] * ufl.grad(du)[k, l], (i, j))
        return residual, ufl.inner(tangent, ufl.grad(v)) * dx

    def deformation_gradient(self) -> np.ndarray:
        return self._F.eval(self.domain, self.cells).reshape(-1, 3, 3)

    def update(self) -> bool:
        """Recompute P and dP/dF at the current u; False (on every rank) if any network
        failed.  Each network starts from its committed state, so the result is a function
        of u alone, and a second call at the same u returns the first one's answer."""
        from fenicsfiber.networks.kernel import MAX_SADDLE_ESCAPES
        from fenicsfiber.networks.stress_measures import first_piola

        started = time.perf_counter()
        F = self.deformation_gradient()
        evaluated = time.perf_counter()
        unchanged = self._evaluated_F is not None and np.array_equal(F, self._evaluated_F)
        if self.domain.comm.allreduce(int(unchanged), op=MPI.MIN):
            return self._evaluated_ok
        admissible = bool(np.all(np.isfinite(F))) and bool(np.all(np.linalg.det(F) > 0))
        self.failures = []
        linearised = 0
        if admissible:
            if self._linearise is None:
                self._linearise = np.zeros(len(F), np.bool_) if self._exact else self.model.barely_moved(F)
            tau, _, dtau, report = self.model.evaluate(F, tangent=True, raise_on_failure=False,
                                                       linearise=self._linearise)
            self.last_report = report
            self.failures = report.failures
            self.point_iterations += report.iterations
            linearised = int(report.linearised.sum())
            self._solves += (len(F) - linearised, linearised)
        self.evaluations += 1
        self._seconds[:2] += (evaluated - started, time.perf_counter() - evaluated)
        # SolverOptions.start = "first_iterate": the step's first evaluation that moved some
        # network (in the first step u = 0 leaves F = I) becomes the start of the step's later
        # ones, which then move the networks by a Newton correction, not a load increment;
        # "second_iterate": the second such evaluation then becomes the start of the rest,
        # which move them by the smaller corrections after the first
        moved = admissible and self.model.rebases_left > 0 and bool(np.any(report.iterations > 0))
        iterations = int(report.iterations.sum()) if admissible else 0
        inadmissible, failed, linearised, moved, iterations = self.domain.comm.allreduce(
            np.array([int(not admissible), len(self.failures), linearised, int(moved), iterations]), op=MPI.SUM)
        if self.domain.comm.rank == 0:
            _log.debug("network evaluation %d: %d iterations (all ranks), %.2f s (rank 0's kernel)%s",
                       self.evaluations, iterations, time.perf_counter() - evaluated,
                       ", the step's start from here on" if moved else "")
        self._linearised_last = linearised > 0
        self._evaluated_F, self._evaluated_ok = F, not (inadmissible or failed)
        if not self._evaluated_ok:
            if self.domain.comm.rank == 0:  # why the iterate is about to be rejected
                _log.warning("macro iterate rejected: %s", f"{failed} network(s) did not converge"
                             if failed else "F non-finite or det F <= 0 at some Gauss point")
            return False
        if moved:
            self.model.rebase()
        self._sigma = tau / np.linalg.det(F)[:, None, None]
        P, dP = first_piola(tau, dtau, F)
        self._P.x.array.reshape(-1, 9)[self._slots] = P.reshape(-1, 9)
        self._dP.x.array.reshape(-1, 81)[self._slots] = dP.reshape(-1, 81)
        # a network the saddle escapes could not bring to a minimum (floppy growth networks
        # at strains ~1e-7, whose compressed fibers buckle one after the other) is left at a
        # saddle whose tangent its neighbours' re-solved states do not follow: measured, one
        # at strain 1.5e-7 had a tangent eigenvalue of −101 kPa where central differences of
        # the re-solved stress give +102 (the others within 0.6–6 kPa); it made the macro
        # tangent of the coarse gel with Ef·Af ×100 indefinite (a saddle rejected at every
        # cut-back), while differences of the assembled residual along that mode gave +353.
        # The saddle test reads the positive part of its tangent; Newton keeps the exact one
        # (with the positive part there too, 1- and 2-rank ū_FA went 2.7e-11 → 1.7e-10 apart)
        self._stuck = self._slots[report.saddle_escapes >= MAX_SADDLE_ESCAPES]
        self._seconds[2] += time.perf_counter() - started
        return True

    def _forget_evaluation(self) -> None:
        """The next update evaluates again and chooses its linearised points again: the
        stress at a given F has changed (tolerance, exact pass) or the trial state is gone."""
        self._evaluated_F = self._linearise = None

    def stability_tangent(self, on: bool) -> None:
        """The Jacobian forms read the tangent for the saddle test (True: the positive part at
        the networks left at a saddle) or Newton's (False)."""
        from fenicsfiber.networks.stress_measures import positive_part

        dP = self._dP.x.array.reshape(-1, 81)
        if on:  # once per load step (the saddle test), not at every update
            if self._exact_stuck is not None:  # a second copy would keep the positive part as exact
                raise RuntimeError("stability_tangent(True) called twice without stability_tangent(False)")
            self._exact_stuck = dP[self._stuck].copy()
            dP[self._stuck] = positive_part(self._exact_stuck.reshape(-1, 3, 3, 3, 3)).reshape(-1, 81)
        elif self._exact_stuck is not None:
            dP[self._stuck] = self._exact_stuck
            self._exact_stuck = None

    # --- TighteningMaterial ---------------------------------------------------
    def tighten(self) -> bool:
        """Growth networks (converged on their stress) get ``stress_rtol`` × TIGHTEN_FACTOR
        for the retries of a failed load step; networks converged on their force alone
        (Delaunay: stress_rtol 0) have nothing to tighten (their force tolerance is
        already near round-off)."""
        options = self.model.options
        if self._scene_options is not None or not options.stress_rtol > 0.0:
            return False
        self._scene_options = options
        self.model.options = dataclasses.replace(options, stress_rtol=options.stress_rtol * TIGHTEN_FACTOR)
        self._forget_evaluation()  # the same F gives another stress now
        return True

    def relax(self) -> None:
        if self._scene_options is not None:
            self.model.options, self._scene_options = self._scene_options, None
            self._forget_evaluation()

    # --- LinearisingMaterial (SolverOptions.skip_tol) -------------------------
    def linearised_last(self) -> bool:
        """Whether the last update linearised some network instead of solving it (the same
        on every rank)."""
        return self._linearised_last

    def set_exact(self, exact: bool) -> None:
        """Solve every network (True: the exact pass that checks a converged state) or let
        the barely moved ones be linearised (False)."""
        self._exact = exact
        self._forget_evaluation()  # in the new mode

    def cauchy_gauss(self) -> np.ndarray:
        """The networks' Cauchy stress (kPa) at the Gauss points of the owned cells, from
        the last update (without the matrix term, which the problem integrates)."""
        return self._sigma

    def commit(self) -> None:
        self.model.commit()
        self._linearise = None  # chosen again at the next solve's first update
        report = self.last_report
        self._regularised.append(0 if report is None else int(report.regularised.sum()))
        self._at_saddle.append(len(self._stuck))  # those of the last update (none before one)
        self._saddle_escapes += 0 if report is None else int(report.saddle_escapes.sum())

    def solver_summary(self) -> dict:
        """Over the committed steps (all ranks): the largest fraction of networks that
        were equilibrated only with the fallback tether, and that fraction at the last step;
        the same for the networks left at a saddle;
        the number of network evaluations (one per Newton iterate), the seconds spent
        (slowest rank) and the per-rank balance (max / mean of kernel time and of points)."""
        comm = self.domain.comm
        counts = self._over_ranks(self._regularised) or [0]
        at_saddle = self._over_ranks(self._at_saddle) or [0]
        points = comm.allreduce(self.model.points, op=MPI.SUM)
        seconds, total = np.zeros(3), np.zeros(3)
        comm.Allreduce(self._seconds, seconds, op=MPI.MAX)
        comm.Allreduce(self._seconds, total, op=MPI.SUM)
        mean_kernel = total[1] / comm.size
        skipped = np.zeros(2, np.int64)
        comm.Allreduce(self._solves, skipped, op=MPI.SUM)
        return {"networks_regularised_max_fraction": float(max(counts) / max(points, 1)),
                "networks_regularised_last_fraction": float(counts[-1] / max(points, 1)),
                # states the saddle escapes could not bring to a minimum (their tangent's positive
                # part serves the macro saddle test): floppy networks at tiny strains, measured:
                # 12.5 % (stress_rtol 1e-6) and 17.7 % (1e-4) at h = 200 µm's first step
                "networks_at_saddle_max_fraction": float(max(at_saddle) / max(points, 1)),
                "networks_at_saddle_last_fraction": float(at_saddle[-1] / max(points, 1)),
                # where the time goes (the slowest rank's seconds; the rest of wall_time_s is
                # assembly, the linear solves and output)
                "network_evaluations": self.evaluations,
                # network Newton iterations over all points and evaluations (all ranks): the
                # kernel's work, which unlike its seconds does not depend on the machine's load
                "network_iterations": self._network_iterations(),
                # point evaluations linearised from the committed solve (SolverOptions.skip_tol)
                "network_solves_skipped_fraction": float(skipped[1] / max(skipped.sum(), 1)),
                "network_saddle_escapes": comm.allreduce(self._saddle_escapes, op=MPI.SUM),
                "time_deformation_gradient_s": float(seconds[0]),
                "time_network_kernel_s": float(seconds[1]),
                "time_stress_update_s": float(seconds[2]),
                # ranks owning the FA cells solve the hardest networks: slowest / mean rank
                "network_kernel_imbalance": float(seconds[1] / mean_kernel) if mean_kernel > 0 else 1.0,
                "network_points_imbalance": float(comm.allreduce(self.model.points, op=MPI.MAX) * comm.size
                                                  / max(points, 1))}

    def rollback(self) -> None:
        self.model.rollback()
        self._forget_evaluation()  # the trial state is gone

    def _network_iterations(self) -> int:
        """Network Newton iterations over all points, evaluations and ranks, those before a
        restart included (collective)."""
        return self.domain.comm.allreduce(self._iterations_before + int(self.point_iterations.sum()), op=MPI.SUM)

    def _over_ranks(self, per_step: list[int]) -> list[int]:
        """A per committed step count (``_regularised``, ``_at_saddle``) summed over the
        ranks (collective)."""
        if not per_step:  # the same on every rank: commits are collective
            return []
        return self.domain.comm.allreduce(np.array(per_step, np.int64), op=MPI.SUM).tolist()

    # --- RestartableMaterial -------------------------------------------------
    def committed_state(self):
        comm = self.domain.comm
        counters = {"regularised": self._over_ranks(self._regularised),
                    "at_saddle": self._over_ranks(self._at_saddle),
                    "saddle_escapes": comm.allreduce(self._saddle_escapes, op=MPI.SUM),
                    "evaluations": self.evaluations,
                    "iterations": self._network_iterations()}
        return self.model.committed_fields(), counters

    def restore_committed(self, fields, counters) -> None:
        self.model.restore_fields(fields)
        root = self.domain.comm.rank == 0  # the counters are sums over ranks: one rank holds them
        self._regularised = [int(c) if root else 0 for c in counters["regularised"]]
        # checkpoints written before this count existed have none: counted from the restart
        self._at_saddle = [int(c) if root else 0 for c in counters.get("at_saddle", [])]
        self._saddle_escapes = int(counters["saddle_escapes"]) if root else 0
        self.evaluations = int(counters["evaluations"])
        # checkpoints written before this counter existed have none: counted from the restart
        self._iterations_before = int(counters.get("iterations", 0)) if root else 0
        self._forget_evaluation()
