"""What a plug-in microscale model builds on (plain numpy, no DOLFINx): the report its
``evaluate`` returns and a base class with the lifecycle a stateless model needs.

A model implements ``fenicsfiber.problem.protocols.MicroscaleModel``::

    class MyLaw(MicroscaleModelBase):
        def evaluate(self, F):                     # F: (points, 3, 3)
            tau, dtau = ...                        # τ = Jσ (kPa), dτ_ij/dF_kl at [:, i, j, k, l]
            return tau, dtau, PointReport(np.zeros(self.points, np.int64))

A model with a state overrides ``commit`` / ``rollback`` (and ``rebase`` /
``rebases_left`` for a warm start); one whose committed state a checkpoint can hold adds
``committed_fields`` / ``restore_fields`` (a ``RestartableModel``).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class PointReport:
    """What ``evaluate`` says besides the stresses: the work per point, (points,) int (0
    where a point's state did not move from its start), and the (point index, residual)
    of each point that failed (its stress NaN), and optionally the boundary term."""

    iterations: np.ndarray
    failures: list[tuple[int, float]] = dataclasses.field(default_factory=list)
    #: the boundary term of volume averaging, (J Q (points, 3) kPa/µm, d(J Q)/dF (points,
    #: 3, 3, 3)), read where the scene switches it on; None: Q = 0 (BoundaryTermReport)
    boundary_term: tuple[np.ndarray, np.ndarray] | None = None


class MicroscaleModelBase:
    """A ``MicroscaleModel`` at ``points`` quadrature points whose evaluations always
    start from its committed state: ``commit``, ``rollback`` and ``rebase`` do nothing and
    ``rebases_left`` is 0.  Subclasses implement ``evaluate(F) -> (τ, dτ/dF, report)``."""

    rebases_left = 0
    #: whether the reports carry the boundary term (``BoundaryTermModel``): a model that
    #: returns one sets this True
    boundary_term = False

    def __init__(self, points: int):
        self._points = int(points)

    @property
    def points(self) -> int:
        return self._points

    def evaluate(self, F: np.ndarray):
        raise NotImplementedError(f"{type(self).__name__} implements no evaluate(F)")

    def commit(self) -> None:
        """The last evaluation's state becomes the committed one (nothing to keep here)."""

    def rollback(self) -> None:
        """The last evaluation's state is forgotten (nothing to forget here)."""

    def rebase(self) -> None:
        """Later evaluations start from the last one's state (never asked: rebases_left 0)."""
