"""Plug-in microscale models the scene tests name (``microscale.model =
"microscale_plugins.py:…"``): the demo's numpy neo-Hookean law behind other contracts."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "demos"))
from plugin_microscale_model import NumpyNeoHookean  # noqa: E402


class Forgetful:
    """A MicroscaleModel that is no RestartableModel (no committed_fields / restore_fields)."""

    rebases_left = 0

    def __init__(self, points, G, nu):
        self._law = NumpyNeoHookean(points.count, G, nu)

    @property
    def points(self):
        return self._law.points

    def evaluate(self, F):
        return self._law.evaluate(F)

    def commit(self):
        self._law.commit()

    def rollback(self):
        pass

    def rebase(self):
        pass


class Softening(NumpyNeoHookean):
    """A state that changes the stress: τ = g τ_NH, g = 1 / (1 + a (I₁max − 3)), with I₁max
    per point the largest I₁ = F : F of the committed states (a Mullins-like softening,
    updated at ``commit`` only, so that within a load step τ(F) and dτ/dF = g dτ_NH/dF
    are exact).  The answer depends on the load steps, and on the state a restart
    restores."""

    def __init__(self, points, G, nu, a):
        super().__init__(points.count, G, nu)
        self.a = a
        self._I1max = np.full(points.count, 3.0)
        self._last_I1 = self._I1max

    def evaluate(self, F):
        tau, dtau, report = super().evaluate(F)
        g = 1.0 / (1.0 + self.a * (self._I1max - 3.0))
        self._last_I1 = np.einsum("nij,nij->n", F, F)
        return tau * g[:, None, None], dtau * g[:, None, None, None, None], report

    def commit(self):
        super().commit()
        self._I1max = np.maximum(self._I1max, self._last_I1)

    def committed_fields(self):
        return {**super().committed_fields(), "I1max": (np.ones(self.points, np.int64), self._I1max.copy())}

    def restore_fields(self, fields):
        super().restore_fields(fields)
        self._I1max = self._last_I1 = np.asarray(fields["I1max"][1], float).copy()


def not_a_model(points):
    return object()


def too_few(points, G=0.26, nu=0.3):
    return NumpyNeoHookean(points.count - 1, G, nu)


def refuses(points, G):
    raise ValueError(f"G must be > 0 kPa, got {G}")


class Faulty(NumpyNeoHookean):
    """The demo's law with one fault in ``evaluate`` from the second call on (the first,
    at F = I, goes through): ``fault`` is "plane" (τ of shape (n, 2, 2)), "none"
    (returns None) or "raises" (a ValueError of its own)."""

    def __init__(self, points, G, nu, fault):
        super().__init__(points.count, G, nu)
        self.fault, self.calls = fault, 0

    def evaluate(self, F):
        self.calls += 1
        tau, dtau, report = super().evaluate(F)
        if self.calls < 2:
            return tau, dtau, report
        if self.fault == "plane":
            return tau[:, :2, :2], dtau, report
        if self.fault == "none":
            return None
        raise ValueError("the law's table ends at stretch 1.001")
