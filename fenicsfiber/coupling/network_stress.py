"""Fiber networks at the quadrature points of a DOLFINx problem (kPa, µm).

``RestartableMicroscaleStress`` with one network per Gauss point as the model: the network kernel
turns F into τ and dτ/dF (static condensation).  The neo-Hookean matrix term is a UFL
energy that HyperelasticProblem adds with the scene's volumetric rule (``matrix``); it
is not part of the quadrature functions.  Beyond a plain microscale model, the networks
may linearise barely moved points (``linearised_last``, ``set_exact``), tighten their
stress tolerance for a failed step's retries (``tighten``, ``relax``: the
``MaterialLifecycle`` of ``fenicsfiber.problem.protocols``), leave a network at a
saddle whose tangent the stability test must not read, and restart from a checkpoint on
any rank count (``RestartableMaterial``).

Macro balance solved: div σ = 0 with σ the volume-averaged network stress plus the
matrix term, or with ``boundary_term`` div σ = Q, the boundary term of volume averaging
that the networks' boundary forces give (docs/model.md §3).
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from mpi4py import MPI

from fenicsfiber.coupling.microscale_stress import RestartableMicroscaleStress, gauss_points
from fenicsfiber.networks.placement import network_assignment

_log = logging.getLogger(__name__)

#: A failed load step's retries converge the growth networks' stress this much tighter
#: (``tighten``).  Measured at h = 200 µm, the first step (λ 0.2) with stress_rtol
#: 1e-4: the noise-limited state was a saddle of the macro energy in 2 of 6 runs of the same
#: scene (one eigenvalue below −1e-3 of the tangent's diagonal; once rejected, cut back, and
#: rejected again at λ 0.1), in neither of 2 runs at 1e-6.
TIGHTEN_FACTOR = 1e-2


class NetworkStress(RestartableMicroscaleStress):
    """Stress supplier for HyperelasticProblem: one network per Gauss point, assigned by
    ``placement`` ("cell" or "position", ``network_assignment``) from ``library``.

    ``matrix`` is a NeoHookean (kPa) that the problem adds at the macro scale, or None;
    ``boundary_term``: the balance div σ = Q (docs/model.md §3)."""

    summary_prefix = "network"

    def __init__(self, domain, library, fibers, matrix=None, options=None, seed: int = 0,
                 placement: str = "cell", service=None, boundary_term: bool = False):
        from fenicsfiber.networks.model import NetworkModel

        layout = gauss_points(domain)
        npts = len(layout.reference)
        ids = network_assignment(placement, layout.original, npts, len(library.networks), seed, layout.positions)
        # ``service``: a NetworkService (network_sharing.py) whose ranks solve the networks
        model = (NetworkModel(library, fibers, ids, options, boundary_term) if service is None
                 else service.model(library, fibers, ids, options, boundary_term))
        super().__init__(domain, model, matrix, layout, boundary_term)
        self._regularised = []  # per committed step: networks equilibrated only with the fallback tether
        self._at_saddle = []  # per committed step: networks the saddle escapes left at a saddle
        self._saddle_escapes = 0  # over the committed steps: saddles the network solver left
        self._solves = np.zeros(2, np.int64)  # this rank's point evaluations: solved, linearised
        self._exact = False  # every network solved (the exact pass; SolverOptions.skip_tol)
        # the points linearised during this Newton solve, chosen at its first update and then
        # kept, so that the residual stays a smooth function of u within the solve
        self._linearise = None
        self._linearised_last = False  # the last update linearised some point (on some rank)
        self._stuck = np.zeros(0, np.int64)  # slots of the networks left at a saddle, last update
        self._exact_stuck = None  # their exact tangent while the saddle test reads the other
        self._scene_options = None  # the scene's solver options while tightened (``tighten``)

    # --- MicroscaleStress's hooks ---------------------------------------------
    def _evaluate(self, F):
        if self._linearise is None:
            self._linearise = np.zeros(len(F), np.bool_) if self._exact else self.model.barely_moved(F)
        tau, _, dtau, report = self.model.solve(F, tangent=True, raise_on_failure=False, linearise=self._linearise)
        linearised = int(report.linearised.sum())
        self._solves += (len(F) - linearised, linearised)
        return tau, dtau, report

    def _counts(self, report) -> list[int]:
        return [0 if report is None else int(report.linearised.sum())]

    def _evaluated(self, iterations, counts, moved, seconds) -> None:
        if self.domain.comm.rank == 0:
            _log.debug("network evaluation %d: %d iterations (all ranks), %.2f s (rank 0's kernel)%s",
                       self.evaluations, iterations, seconds, ", the step's start from here on" if moved else "")
        self._linearised_last = counts[0] > 0

    def _failure_reason(self, failed) -> str:
        return f"{failed} network(s) did not converge"

    def _accepted(self, report) -> None:
        from fenicsfiber.networks.kernel import MAX_SADDLE_ESCAPES

        # a network the saddle escapes could not bring to a minimum is left at a saddle whose
        # tangent its neighbours' states do not follow: the saddle test reads the positive
        # part of its tangent, Newton the exact one (docs/studies/stability.md, "Networks
        # left at a saddle")
        self._stuck = self._slots[report.saddle_escapes >= MAX_SADDLE_ESCAPES]

    def _forget_evaluation(self) -> None:
        """Also chooses the linearised points again."""
        super()._forget_evaluation()
        self._linearise = None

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

    # --- MaterialLifecycle: a more accurate stress ------------------------------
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

    # --- MaterialLifecycle: linearised points (SolverOptions.skip_tol) ---------
    def linearised_last(self) -> bool:
        """Whether the last update linearised some network instead of solving it (the same
        on every rank)."""
        return self._linearised_last

    def set_exact(self, exact: bool) -> None:
        """Solve every network (True: the exact pass that checks a converged state) or let
        the barely moved ones be linearised (False)."""
        self._exact = exact
        self._forget_evaluation()  # in the new mode

    # --- QuadraturePointMaterial ---------------------------------------------
    def commit(self) -> None:
        super().commit()
        self._linearise = None  # chosen again at the next solve's first update
        report = self.last_report
        self._regularised.append(0 if report is None else int(report.regularised.sum()))
        self._at_saddle.append(len(self._stuck))  # those of the last update (none before one)
        self._saddle_escapes += 0 if report is None else int(report.saddle_escapes.sum())

    def solver_summary(self) -> dict:
        """``MicroscaleStress``'s, and over the committed steps (all ranks): the largest
        fraction of networks that were equilibrated only with the fallback tether, and that
        fraction at the last step; the same for the networks left at a saddle; the
        fraction of point evaluations linearised and the saddle escapes."""
        comm = self.domain.comm
        counts = self._over_ranks(self._regularised) or [0]
        at_saddle = self._over_ranks(self._at_saddle) or [0]
        points = comm.allreduce(self.model.points, op=MPI.SUM)
        skipped = np.zeros(2, np.int64)
        comm.Allreduce(self._solves, skipped, op=MPI.SUM)
        return {"networks_regularised_max_fraction": float(max(counts) / max(points, 1)),
                "networks_regularised_last_fraction": float(counts[-1] / max(points, 1)),
                # states the saddle escapes could not bring to a minimum (their tangent's positive
                # part serves the macro saddle test): floppy networks at tiny strains, measured:
                # 12.5 % (stress_rtol 1e-6) and 17.7 % (1e-4) at h = 200 µm's first step
                "networks_at_saddle_max_fraction": float(max(at_saddle) / max(points, 1)),
                "networks_at_saddle_last_fraction": float(at_saddle[-1] / max(points, 1)),
                # point evaluations linearised from the committed solve (SolverOptions.skip_tol)
                "network_solves_skipped_fraction": float(skipped[1] / max(skipped.sum(), 1)),
                "network_saddle_escapes": comm.allreduce(self._saddle_escapes, op=MPI.SUM),
                **super().solver_summary(), **self.model.balance()}

    def _over_ranks(self, per_step: list[int]) -> list[int]:
        """A per committed step count (``_regularised``, ``_at_saddle``) summed over the
        ranks (collective)."""
        if not per_step:  # the same on every rank: commits are collective
            return []
        return self.domain.comm.allreduce(np.array(per_step, np.int64), op=MPI.SUM).tolist()

    # --- RestartableMaterial -------------------------------------------------
    def _counters(self) -> dict:
        return {"regularised": self._over_ranks(self._regularised),
                "at_saddle": self._over_ranks(self._at_saddle),
                "saddle_escapes": self.domain.comm.allreduce(self._saddle_escapes, op=MPI.SUM),
                **super()._counters()}

    def restore_committed(self, fields, counters) -> None:
        super().restore_committed(fields, counters)
        root = self.domain.comm.rank == 0  # the counters are sums over ranks: one rank holds them
        self._regularised = [int(c) if root else 0 for c in counters["regularised"]]
        # checkpoints written before this count existed have none: counted from the restart
        self._at_saddle = [int(c) if root else 0 for c in counters.get("at_saddle", [])]
        self._saddle_escapes = int(counters["saddle_escapes"]) if root else 0
