"""A cell that adjusts its force over time towards a set point (docs/model.md §7; nN, s).

The cell's force follows the first-order rate law

    df/dt = k (1 − g(f)/g*),

k (nN/s) the rate far from the set point, g the held quantity of the quasi-static
state at force f (``set_points``).  Its only fixed point is g(f) = g*, the static set
point that ``set_point.SetPointProblem`` solves for at once.  Time is stepped
explicitly: from the committed state (t_n, f_n, g_n) the next force is
f_n + (t − t_n) k (1 − g_n/g*), and the gel is solved at it, quasi-statically.  The
load factor of ``solve_load_path`` is t/duration, so a failed solve halves the time
step (still an explicit step of the same law, only shorter).  Explicit Euler on this
law is monotone while Δt·k·g'(f)/g* < 1, with g' the slope of the set point against
the force: ``series`` records every step, and ``overshoot`` says whether it was not.
"""

from __future__ import annotations

import numpy as np

from fenicsfiber.problem.set_point import LoadControl
from fenicsfiber.problem.set_points import SetPoint


class FeedbackProblem(LoadControl):
    """A ``LoadSteppedProblem`` over a traction ``problem`` (point loads of 1 nN in total):
    the cell force after time t = load factor × ``duration`` (s) of the rate law."""

    def __init__(self, problem, set_point: SetPoint, target: float, rate: float, duration: float):
        super().__init__(problem, set_point)
        self.target, self.rate, self.duration = float(target), float(rate), float(duration)
        self.time = self.value = 0.0  # the committed state, with the force
        self.series = [(0.0, 0.0, 0.0)]  # (t s, f nN, g) of every committed step
        self._time_trial = 0.0

    def describe_state(self) -> str:
        return f"t = {self._time_trial:.6g} s, cell force {self.problem.load_factor:.6g} nN; " + \
            self.problem.describe_state()

    def set_load(self, load_factor: float) -> None:
        self._time_trial = float(load_factor) * self.duration
        step = self._time_trial - self.time
        self.problem.set_load(self.force + step * self.rate * (1.0 - self.value / self.target))

    def commit(self) -> None:
        problem = self.problem
        problem.commit()
        self.time, self.force = self._time_trial, problem.load_factor
        self.set_point.commit(problem.u.x.petsc_vec, self.force)
        self.value = self.set_point.value(problem.u.x.petsc_vec, self.force)
        self.series.append((self.time, self.force, self.value))

    def control_state(self) -> dict:
        return {"time": self.time, "force": self.force, "value": self.value, "series": self.series,
                "set_point": self.set_point.state()}

    def restore_control(self, state: dict) -> None:
        self.time, self.force, self.value = state["time"], state["force"], state["value"]
        self.series = [tuple(row) for row in state["series"]]
        self.set_point.restore(state["set_point"])
        self.problem.set_load(self.force)

    def met_at(self, tolerance: float) -> float | None:
        """The first time (s) at which abs(1 − g/g*) ≤ ``tolerance``, or None."""
        for t, _, g in self.series:
            if abs(1.0 - g / self.target) <= tolerance:
                return t
        return None

    @property
    def overshoot(self) -> bool:
        """Whether the set point was passed at some step (a time step too long for the law)."""
        return bool(np.any(np.array([g for _, _, g in self.series]) > self.target * (1.0 + 1e-12)))
