"""The [loading] section of a scene: a prescribed cell force, a set point the cell holds,
a cell that adjusts its force over time, or simple shear (units µm, nN, Pa, s).

A set point names the quantity (``SET_POINTS``: FA displacement in µm, the work of the
cell's force in nN·µm, the FA's mean largest principal stress in Pa) and its target;
the force that reaches it is the run's answer (docs/model.md §7).
"""

from __future__ import annotations

import dataclasses

from fenicsfiber.errors import SceneError
from fenicsfiber.validation import require_choice, require_int, require_positive

#: The quantities a cell can hold, with their units (``problem.set_points``).
SET_POINTS = {"fa_displacement": "µm", "work": "nN·µm", "fa_stress": "Pa"}
#: What a whole cell can hold: the mean |u| over all its adhesions' nodes, or its work.
CELL_SET_POINTS = ("fa_displacement", "work")


def _check_stepping(loading) -> None:
    require_int("loading.steps", loading.steps)
    require_int("loading.max_cutbacks", loading.max_cutbacks, minimum=0)


@dataclasses.dataclass(frozen=True)
class FocalAdhesionLoading:
    total_force: float = 6.0  # nN, split equally over the FA nodes, in −x
    steps: int = 55  # a scene's comes from its preset (PRESETS) unless it gives one
    max_cutbacks: int = 8

    def __post_init__(self):
        # > 0: a zero force has nothing to measure (its K_eff is 0/0, NaN in metrics.json)
        require_positive("loading.total_force", self.total_force)
        _check_stepping(self)


def _check_set_point(loading) -> None:
    require_choice("loading.set_point", loading.set_point, set(SET_POINTS))
    require_positive(f"loading.target ({SET_POINTS[loading.set_point]})", loading.target)


@dataclasses.dataclass(frozen=True)
class SetPointLoading:
    """The FA traction's magnitude is the unknown that brings ``set_point`` to ``target``,
    ramped over ``steps`` equal steps of the target."""

    set_point: str = "fa_displacement"
    target: float = 1.0  # in SET_POINTS[set_point]
    steps: int = 55
    max_cutbacks: int = 8

    def __post_init__(self):
        _check_set_point(self)
        _check_stepping(self)


@dataclasses.dataclass(frozen=True)
class FeedbackLoading:
    """The cell raises its force at ``rate`` (nN/s) scaled by how far it is from its set
    point, df/dt = rate·(1 − g/target), one quasi-static solve per ``time_step`` (s),
    for ``duration`` (s); met where abs(1 − g/target) ≤ ``tolerance`` (docs/model.md §7)."""

    set_point: str = "fa_displacement"
    target: float = 1.0
    rate: float = 1.0  # nN/s
    time_step: float = 1.0  # s
    duration: float = 60.0  # s
    tolerance: float = 1e-3
    max_cutbacks: int = 8  # halvings of a time step whose solve failed

    def __post_init__(self):
        _check_set_point(self)
        for name in ("rate", "time_step", "duration", "tolerance"):
            require_positive(f"loading.{name}", getattr(self, name))
        if self.time_step > self.duration:
            raise SceneError(f"loading.time_step = {self.time_step} s must be <= loading.duration = "
                             f"{self.duration} s")
        if self.tolerance >= 1.0:
            raise SceneError(f"loading.tolerance must lie in (0, 1) (relative to the target), got {self.tolerance}")
        if abs(self.duration / self.time_step - round(self.duration / self.time_step)) > 1e-9 * self.steps:
            raise SceneError(f"loading.duration = {self.duration} s must be a whole number of "
                             f"loading.time_step = {self.time_step} s")
        require_int("loading.max_cutbacks", self.max_cutbacks, minimum=0)

    @property
    def steps(self) -> int:
        """The time steps: what a load step is to the other loadings."""
        return max(1, round(self.duration / self.time_step))


@dataclasses.dataclass(frozen=True)
class SimpleShearLoading:
    max_shear_strain: float = 0.5
    steps: int = 10
    max_cutbacks: int = 8

    def __post_init__(self):
        require_positive("loading.max_shear_strain", self.max_shear_strain)
        _check_stepping(self)


@dataclasses.dataclass(frozen=True)
class CellLoading:
    """A whole cell on a 3D gel: its adhesions' forces are in [cell], ramped over ``steps``;
    or, with ``set_point``, the factor on them is the unknown that brings the cell's
    ``set_point`` (``CELL_SET_POINTS``) to ``target``, ramped over the steps."""

    steps: int = 5
    max_cutbacks: int = 8
    set_point: str = ""  # "": the forces of [cell] as given
    target: float = 0.0

    def __post_init__(self):
        _check_stepping(self)
        if self.set_point:
            require_choice("loading.set_point", self.set_point, set(CELL_SET_POINTS))
            require_positive(f"loading.target ({SET_POINTS[self.set_point]})", self.target)
        elif self.target:
            raise SceneError(f"loading.target = {self.target:g} needs loading.set_point "
                             f"(one of {', '.join(CELL_SET_POINTS)}) in a cell scene")


#: loading.type -> its section's dataclass: the paper's gel loaded through the FA (a
#: force, a set point, feedback), a whole cell on a 3D gel, or simple shear.
LOADINGS = {"focal_adhesion": FocalAdhesionLoading, "set_point": SetPointLoading, "feedback": FeedbackLoading,
            "cell": CellLoading, "simple_shear": SimpleShearLoading}
TRACTION_LOADINGS = ("focal_adhesion", "set_point", "feedback")


def check_against_geometry(loading, geometry) -> None:
    """A set point the gel cannot reach: an FA displacement beyond the FA's inner edge
    would carry it through the cell's centre plane (the symmetry plane x = 0)."""
    if isinstance(loading, (SetPointLoading, FeedbackLoading)) and loading.set_point == "fa_displacement" \
            and loading.target >= geometry.fa_start:
        raise SceneError(f"loading.target = {loading.target} µm must be < geometry.fa_start = {geometry.fa_start} µm "
                         "for an FA displacement set point: the FA's inner edge would cross the cell's centre plane")
