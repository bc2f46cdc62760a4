"""What a network solve is asked and what it answers: the solver's options
(``SolverOptions``, the scene's ``[network.solver]``), the per-point ``Report`` of a
solve, and the error naming the networks that did not converge.  Plain numpy."""

from __future__ import annotations

import dataclasses

import numpy as np


class NetworkConvergenceError(RuntimeError):
    """Some networks did not reach equilibrium; ``failures`` lists (point index, residual)."""

    def __init__(self, failures):
        self.failures = failures
        shown = ", ".join(f"#{i} (residual {r:.3e})" for i, r in failures[:8])
        super().__init__(f"{len(failures)} network(s) did not converge: {shown}"
                         + (" ..." if len(failures) > 8 else ""))


#: SolverOptions.start values, and how many of a load step's evaluations that moved the
#: networks become the start of its later ones (NetworkModel.rebase).
STARTS = {"committed": 0, "first_iterate": 1, "second_iterate": 2}


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    rtol: float = 1e-8  # × max |fiber force|
    atol: float = 1e-8  # × Ef·Af·max|E|: the fiber force scale, which vanishes with the strain E
    stress_rtol: float = 0.0  # also converged where a full Newton step would move τ by less (0: off)
    tether: float = 0.0  # × Ef·Af: springs from interior nodes to F X (regularises floppy modes)
    fallback_tether: float = 0.0  # × Ef·Af: the tether of the last retries (×10, ×100 if they fail), reported as regularised (0: none)
    max_iterations: int = 200
    predictor: bool = True  # warm start along dx/dF (affine ΔF·X before a sensitivity exists)
    # a point whose F (at the first Newton iterate of a load step) moved by at most this
    # (largest component of F − F_c) since its last committed solve is not solved during
    # that step's Newton solve: τ = τ_c + dτ/dF_c : (F − F_c) (0: off). The macro problem
    # then re-checks the converged state with every network solved (the exact pass)
    skip_tol: float = 0.0
    # where a load step's network solves start: "committed" (the last converged step's
    # state, at every Newton iterate), "first_iterate" (the networks' equilibrium at the
    # step's first iterate that moved them, NetworkModel.rebase; still a function of u
    # for the rest of the step) or "second_iterate" (the same for the step's second
    # iterate, then the equilibrium at that one for the rest: a function of u from the
    # third iterate on)
    start: str = "committed"
    # a load step's first solve of each network (from the committed state) starts along
    # the network's own last step instead of the affine increment alone:
    # x_c + a (x_c − x_prev) − a (F_c − F_prev) X, a = ⟨ΔF, ΔF_prev⟩ / |ΔF_prev|² in
    # [0, SECANT_MAX]; a function of the committed states and F (needs predictor = false)
    secant: bool = False

    def __post_init__(self):
        if not (self.rtol > 0 and self.atol > 0):
            raise ValueError(f"network solver tolerances must be > 0, got rtol={self.rtol}, atol={self.atol}")
        for name in ("tether", "fallback_tether"):
            if not (0.0 <= getattr(self, name) < 1.0):
                raise ValueError(f"network solver {name} must be in [0, 1) (× Ef·Af), got {getattr(self, name)}")
        if not (0.0 <= self.stress_rtol < 1.0):
            raise ValueError(f"network solver stress_rtol must be in [0, 1), got {self.stress_rtol}")
        if not (0.0 <= self.skip_tol < 0.1):
            raise ValueError(f"network solver skip_tol must be in [0, 0.1), got {self.skip_tol}")
        for name in ("predictor", "secant"):  # "no" would be truthy: the option on
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"network solver {name} must be true or false, got {getattr(self, name)!r}")
        if self.secant and self.predictor:
            raise ValueError("network solver secant needs predictor = false (both move the start)")
        if self.start not in STARTS:
            raise ValueError(f"network solver start must be one of {sorted(STARTS)}, got {self.start!r}")
        if not isinstance(self.max_iterations, int) or self.max_iterations < 1:
            raise ValueError(f"network solver max_iterations must be an integer >= 1, got {self.max_iterations}")


@dataclasses.dataclass
class Report:
    codes: np.ndarray
    iterations: np.ndarray
    residuals: np.ndarray
    saddle_escapes: np.ndarray  # converged states rejected as saddles, left along negative curvature
    linearised: np.ndarray  # not solved: stress linearised from the committed solve (SolverOptions.skip_tol)
    # (J Q, d(J Q)/dF): the boundary term per reference volume (kPa/µm) and its derivative
    # (networks/boundary_term.py), where the model was built with boundary_term=True
    boundary_term: tuple[np.ndarray, np.ndarray | None] | None = None

    @property
    def converged(self) -> np.ndarray:
        """Equilibrated, with or without the fallback tether."""
        return (self.codes == 0) | (self.codes == 3)

    @property
    def regularised(self) -> np.ndarray:
        """Equilibrated only with ``SolverOptions.fallback_tether``."""
        return self.codes == 3

    @property
    def failures(self) -> list[tuple[int, float]]:
        return [(int(i), float(self.residuals[i])) for i in np.nonzero(~self.converged)[0]]
