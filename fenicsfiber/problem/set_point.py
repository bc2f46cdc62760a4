"""Set-point loading: the cell force is the unknown that holds a quantity at its target
(docs/model.md §7; µm, nN).

The FA traction keeps its distribution f (the nodal forces of 1 nN in total); its
magnitude λ (nN) joins u as an unknown, and the set point g(u, λ) = s·g* closes the
system, s the load factor ramped 0 → 1 by ``solve_load_path`` as for a force:

    R(u, λ) = f_int(u) − λ f = 0,        c(u, λ) = g(u, λ) − s g* = 0.

Each Newton iteration is the bordered step: with K the tangent SNES has just factorised
and y = K⁻¹R its step at fixed λ, one more solve with the same factor gives z = K⁻¹ f,
and the linearised constraint then fixes the force change,

    δλ = −(c − g'[y, 0]) / g'[z, 1],     δu = −y + δλ z,

exact in g' (``set_points``).  It runs inside SNES as the line search's pre-check,
before the step damping, which scales δλ with δu.  A solve converges when SNES's own
test passes and abs(c) ≤ snes_rtol·s g*.  The first load step starts from the linear
response at rest, λ₀ = (s g* / g₀)^(1/degree) with g₀ = ``at_rest(K₀⁻¹ f)``.

Past a limit point of the force the tangent K has a negative eigenvalue, and the state
is still stable under this control: with the force's conjugate displacement f·u held,
the tangent's negative count on {w : f·w = 0} is ν(K) − 1 + [f·K⁻¹f > 0] (the inertia
of K bordered by f), which the problem's saddle test counts instead of ν(K).
"""

from __future__ import annotations

import numpy as np

from fenicsfiber.errors import ConvergenceError, SceneError
from fenicsfiber.problem.set_points import SetPoint


class LoadControl:
    """What a load control over a traction ``problem`` passes through to it: the
    ``LoadSteppedProblem`` parts that are the problem's own."""

    def __init__(self, problem, set_point: SetPoint):
        if not isinstance(set_point, SetPoint):
            raise TypeError(f"set_point must implement SetPoint, got {type(set_point).__name__}")
        self.problem, self.set_point = problem, set_point
        self.force = 0.0  # the committed cell force (nN)

    u = property(lambda self: self.problem.u)
    V = property(lambda self: self.problem.V)
    material = property(lambda self: self.problem.material)
    diagnosis = property(lambda self: self.problem.diagnosis)
    noise_limited = property(lambda self: self.problem.noise_limited)
    accuracy_limited = property(lambda self: self.problem.accuracy_limited)
    max_iterations = property(lambda self: self.problem.max_iterations)
    supplied_at_points = property(lambda self: self.problem.supplied_at_points)

    def tighten_material(self) -> bool:
        return self.problem.tighten_material()

    def relax_material(self) -> None:
        self.problem.relax_material()

    def solve(self) -> tuple[bool, int, float]:
        return self.problem.solve()

    def rollback(self) -> None:
        self.problem.rollback()
        self.problem.set_load(self.force)

    def current_value(self) -> float:
        """g at the problem's current state (collective)."""
        return self.set_point.value(self.problem.u.x.petsc_vec, self.problem.load_factor)


class SetPointProblem(LoadControl):
    """A ``LoadSteppedProblem`` over a traction ``problem`` (HyperelasticProblem whose point
    loads total 1 nN) that holds ``set_point`` at ``target`` at full load; ``force``
    is the committed cell force (nN)."""

    def __init__(self, problem, set_point: SetPoint, target: float):
        super().__init__(problem, set_point)
        self.target = float(target)
        self.force_previous = None  # λ at the step before the last committed one
        self.level, self.level_previous = 0.0, None  # their load factors s
        self.level_trial, self.goal = 0.0, 0.0
        self._traction = problem.traction_vector()
        self._z = self._traction.duplicate()
        self._pending = 0.0
        problem.border = self
        problem.side_condition = self._satisfied

    def describe_state(self) -> str:
        return (f"cell force {self.problem.load_factor:.6g} nN, {self.set_point.name} "
                f"{self.current_value():.6g} {self.set_point.unit}; " + self.problem.describe_state())

    # --- LoadSteppedProblem -------------------------------------------------------
    def set_load(self, load_factor: float) -> None:
        """Aim at s·g* (s = ``load_factor``); the force starts extrapolated linearly in s
        through the last two committed steps, as solve_load_path extrapolates u."""
        s = float(load_factor)
        self.level_trial, self.goal = s, s * self.target
        force = self.force
        if self.force_previous is not None and s != self.level:
            force += (s - self.level) / (self.level - self.level_previous) * (self.force - self.force_previous)
        self.problem.set_load(force)

    def solve(self) -> tuple[bool, int, float]:
        if self.problem.load_factor == 0.0:
            self._start_from_rest()
        return super().solve()

    def commit(self) -> None:
        problem = self.problem
        problem.commit()
        self.set_point.commit(problem.u.x.petsc_vec, problem.load_factor)
        self.force_previous, self.level_previous = self.force, self.level
        self.force, self.level = problem.load_factor, self.level_trial

    def control_state(self) -> dict:
        return {"force": self.force, "force_previous": self.force_previous, "level": self.level,
                "level_previous": self.level_previous, "set_point": self.set_point.state()}

    def restore_control(self, state: dict) -> None:
        self.force, self.force_previous = state["force"], state["force_previous"]
        self.level, self.level_previous = state["level"], state["level_previous"]
        self.set_point.restore(state["set_point"])
        self.problem.set_load(self.force)

    # --- the border inside SNES (HyperelasticProblem calls these) -----------------
    def correct(self, x, y) -> None:
        """Turn SNES's step y at fixed force into the bordered step (module docstring)."""
        problem, g = self.problem, self.set_point
        problem.solve_with_tangent(self._traction, self._z)
        load = problem.load_factor
        c = g.value(x, load) - self.goal
        slope = g.derivative(x, load, self._z, 1.0)
        if not np.isfinite(slope) or slope == 0.0:
            raise ConvergenceError(f"the set point {g.name} does not change with the cell force at "
                                   f"{load:.6g} nN (its derivative along the force is {slope!r})", self.level)
        self._pending = -(c - g.derivative(x, load, y, 0.0)) / slope
        y.axpy(-self._pending, self._z)

    def advance(self, scale: float) -> None:
        """The force moves with the (damped) step: λ + scale·δλ."""
        self.problem.set_load(self.problem.load_factor + scale * self._pending)
        self._pending = 0.0

    def constrained_negative(self, negative: int, solve) -> int:
        """The stability tangent's negative eigenvalues on {w : f·w = 0}, from its ``negative``
        ones and ``solve(b, x)`` with its factor (module docstring)."""
        if negative == 0:
            return 0
        solve(self._traction, self._z)
        return negative - 1 + int(self._traction.dot(self._z) > 0.0)

    def _satisfied(self, tolerance: float) -> bool:
        return abs(self.current_value() - self.goal) <= tolerance * abs(self.goal)

    def _start_from_rest(self) -> None:
        """u, λ of the linear response that meets the first step's goal."""
        problem, g = self.problem, self.set_point
        problem.solve_with_tangent(self._traction, self._z, assemble=True)
        rest = g.at_rest(self._z)
        if not (np.isfinite(rest) and rest > 0.0):
            raise SceneError(f"loading.set_point = {g.name!r}: it does not rise with the cell force from rest "
                             f"(its linear response to 1 nN is {rest!r} {g.unit}), so no force reaches a target > 0")
        force = (self.goal / rest) ** (1.0 / g.degree)
        problem.u.x.petsc_vec.axpy(force, self._z)
        problem.u.x.scatter_forward()
        problem.set_load(force)
