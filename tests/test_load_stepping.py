"""Load stepping (fenicsfiber.problem.load_stepping) on a stand-in problem whose solve
fails above a given load increment: cut-backs, the tightened retry, giving up."""
import numpy as np
import pytest

from fenicsfiber.errors import ConvergenceError
from fenicsfiber.problem import solve_load_path

from conftest import RANK_FREE

pytestmark = RANK_FREE


class FakeProblem:
    """A load-controlled 'solver' that fails for increments above a threshold."""

    class _X:
        def __init__(self):
            self.array = np.zeros(3)

    class _U:
        def __init__(self):
            self.x = FakeProblem._X()

    max_iterations = 25
    diagnosis = None
    noise_limited = False
    accuracy_limited = True  # so that only tighten_material's False keeps the cut-backs as they were

    def __init__(self, max_increment):
        self.u = self._U()
        self.max_increment = max_increment
        self.load_factor = 0.0
        self.converged_at = 0.0

    def rollback(self):
        pass

    def tighten_material(self):
        return False

    def relax_material(self):
        pass

    def describe_state(self):
        return f"stand-in at {self.converged_at}"

    def set_load(self, load):
        self.load_factor = load

    def commit(self):
        self.converged_at = self.load_factor

    def solve(self):
        # the increment from the last converged load, whatever the starting guess
        ok = self.load_factor - self.converged_at <= self.max_increment + 1e-12
        ok = ok and (self.load_factor < 1.0 or getattr(self, "solve_at_full_load", True))
        if ok:
            self.u.x.array[:] = self.load_factor
        else:
            self.u.x.array[:] = np.nan  # a diverged solve leaves garbage behind
        return ok, 3, 0.0 if ok else 1e3


def test_cutback_recovers_and_reaches_full_load():
    problem = FakeProblem(max_increment=0.1)
    history = solve_load_path(problem, steps=2, max_cutbacks=4)
    assert history[-1].load_factor == pytest.approx(1.0)
    assert any(r.cutbacks > 0 for r in history)
    assert np.all(np.diff([r.load_factor for r in history]) <= 0.1 + 1e-12)


class TighteningFakeProblem(FakeProblem):
    """Fails above ``max_increment`` unless its material is tightened."""

    def __init__(self, max_increment, accuracy_limited):
        super().__init__(max_increment)
        self.accuracy_limited, self.tight, self.calls = accuracy_limited, False, []

    def tighten_material(self):
        self.calls.append("tighten")
        self.tight = True
        return True

    def relax_material(self):
        self.calls.append("relax")
        self.tight = False

    def solve(self):
        if self.tight:
            self.u.x.array[:] = self.load_factor
            return True, 3, 0.0
        converged, iterations, residual = super().solve()
        self.diagnosis = None if converged else f"stalled at {self.load_factor}"
        return converged, iterations, residual


def test_only_a_failure_on_the_microscale_accuracy_is_retried_tightened():
    on_noise = TighteningFakeProblem(0.1, accuracy_limited=True)
    history = solve_load_path(on_noise, steps=2, max_cutbacks=4)
    assert [r.load_factor for r in history] == [0.5, 1.0]  # the same increments, no cut-back
    assert all(r.tightened and r.cutbacks == 0 for r in history)
    # each step records why its first try failed
    assert [r.tightened_because for r in history] == ["stalled at 0.5", "stalled at 1.0"]
    assert on_noise.calls == ["tighten", "relax"] * 2
    elsewhere = TighteningFakeProblem(0.1, accuracy_limited=False)  # e.g. an inverted element
    history = solve_load_path(elsewhere, steps=2, max_cutbacks=4)
    assert elsewhere.calls == [] and history[-1].load_factor == pytest.approx(1.0)
    assert any(r.cutbacks > 0 for r in history) and not any(r.tightened for r in history)
    assert all(r.tightened_because is None for r in history)


def test_cutback_gives_up_with_last_converged_state():
    problem = FakeProblem(max_increment=0.01)
    with pytest.raises(ConvergenceError, match="cut-back") as err:
        solve_load_path(problem, steps=2, max_cutbacks=2)
    assert err.value.last_converged_load == 0.0
    assert np.all(problem.u.x.array == 0.0)


def test_a_load_that_always_fails_is_not_approached_forever():
    """Failing at full load from every start: the increments after each success would
    shrink without end; the floor nominal/2^max_cutbacks stops the run instead."""
    problem = FakeProblem(max_increment=1.0)
    problem.solve_at_full_load = False
    with pytest.raises(ConvergenceError, match="cut-back") as err:
        solve_load_path(problem, steps=2, max_cutbacks=3)
    assert 0.9 < err.value.last_converged_load < 1.0
    assert problem.u.x.array[0] == err.value.last_converged_load
