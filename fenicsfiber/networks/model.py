"""Batched network constitutive model: one network per quadrature point (kPa, nondimensional F).

``NetworkModel.solve(F)`` equilibrates every point's network in parallel (numba
prange) and returns τ = Jσ, σ and, on request, the consistent tangent dτ/dF.  It
implements ``fenicsfiber.problem.protocols.NetworkSolver`` (a ``MicroscaleModel`` whose
``evaluate(F)`` is ``solve`` with the tangent): every evaluation starts
from the committed state (interior node positions, dx/dF predictor, tether choice),
never from the previous trial, so τ is a function of F and the committed state alone;
``commit()`` after a converged macro step takes the last evaluation's state,
``rollback()`` after a cut-back forgets it; ``rebase()`` (SolverOptions.start =
"first_iterate" or "second_iterate") starts the rest of a load step from its first (or
second) iterate's state.
"""

from __future__ import annotations

import numpy as np

from fenicsfiber.networks.fiber_law import FiberParameters
from fenicsfiber.networks.network import Network
from fenicsfiber.networks.solve_options import (STARTS, NetworkConvergenceError, Report,  # noqa: F401
                                                SolverOptions)
from fenicsfiber.networks.symbolic import analyse


class CompiledLibrary:
    """A list of networks as concatenated arrays with their symbolic factorisations."""

    def __init__(self, networks):
        if not networks:
            raise ValueError("a network library needs at least one network")
        patterns = [analyse(n) for n in networks]
        cat = lambda arrays: np.ascontiguousarray(np.concatenate(arrays))
        ptr = lambda sizes: np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.networks = networks
        self.node_ptr = ptr([len(n.nodes) for n in networks])
        self.X = cat([n.nodes for n in networks]).astype(np.float64)
        self.node_dof = cat([p.node_dof for p in patterns])
        self.fiber_ptr = ptr([len(n.fibers) for n in networks])
        self.fibers = cat([n.fibers for n in networks]).astype(np.int64)
        self.L = cat([n.lengths for n in networks])
        self.fiber_map = cat([p.fiber_map for p in patterns])
        self.ndof = np.array([p.ndof for p in patterns], np.int64)
        self.dof_ptr = ptr(self.ndof)
        self.colptr = cat([p.colptr for p in patterns])
        self.nnz_ptr = ptr([len(p.rowidx) for p in patterns])
        self.rowidx = cat([p.rowidx for p in patterns])
        self.rowptr = cat([p.rowptr for p in patterns])
        self.rent_ptr = ptr([len(p.rowcol) for p in patterns])
        self.rowcol = cat([p.rowcol for p in patterns])
        self.rowoff = cat([p.rowoff for p in patterns])
        self.total_length = np.array([n.total_length for n in networks])
        # reference interior positions in elimination order
        self.x_reference = []
        for n, p in zip(networks, patterns):
            x = np.empty(p.ndof)
            interior = n.interior
            for a in interior:
                x[p.node_dof[a]:p.node_dof[a] + 3] = n.nodes[a]
            self.x_reference.append(x)


class NetworkModel:
    """Networks at ``len(network_of_point)`` quadrature points, drawn from ``library``;
    with ``boundary_term`` each solve's report carries the boundary term of volume
    averaging (``Report.boundary_term``, docs/model.md §3)."""

    def __init__(self, library: CompiledLibrary, fibers: FiberParameters, network_of_point,
                 options: SolverOptions | None = None, boundary_term: bool = False):
        self.library, self.fibers = library, fibers
        self.boundary_term = bool(boundary_term)
        self.options = options or SolverOptions()
        assignment = np.asarray(network_of_point, np.int64)
        if assignment.ndim != 1 or assignment.min() < 0 or assignment.max() >= len(library.networks):
            raise ValueError(f"network_of_point must index the {len(library.networks)} library networks")
        self.network_of_point = assignment
        # σ = Σ x̂ f / (J a²), a = sqrt(L̂ Af / φ) the physical RVE side (µm)
        sides = np.array([fibers.rve_side(t) for t in library.total_length])
        self.inv_a2 = 1.0 / sides**2
        self.inv_a3 = 1.0 / sides**3
        sizes = library.ndof[assignment]
        self.x_ptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        x = np.concatenate([library.x_reference[k] for k in assignment]) if len(assignment) else np.empty(0)
        # the committed state; ``x``, ``sens``, ... are the last evaluation's trial copy
        self._committed = {
            "x": x,
            "sens": np.zeros(9 * len(x)) if self.options.predictor else np.zeros(0),
            "F_last": np.tile(np.eye(3), (len(assignment), 1, 1)),
            "has_sens": np.zeros(len(assignment), np.bool_),
            # points that needed the fallback tether go straight to it from the next step
            # on (a plain retry from a tethered state costs hundreds of steps per load
            # step; the tether moves the stress by ~1e-6 of itself per 1e-6 of tether at
            # finite strain); switched only at commit, so a step's residual stays a
            # function of F
            "prefer_tether": np.zeros(len(assignment), np.bool_),
            # τ and dτ/dF of the last solve at F_last, for SolverOptions.skip_tol (has_base:
            # the point has been solved with its tangent since the reference state)
            "tau_base": np.zeros((len(assignment), 3, 3)),
            "dtau_base": np.zeros((len(assignment), 81)),
            "has_base": np.zeros(len(assignment), np.bool_),
            # the boundary forces per face pair and their derivative of that solve (boundary_term)
            "face_base": np.zeros((len(assignment), 9 if self.boundary_term else 0)),
            "dface_base": np.zeros((len(assignment), 81 if self.boundary_term else 0)),
            # SolverOptions.secant: the committed state one step before (x, F_last)
            "x_prev": x.copy() if self.options.secant else np.zeros(0),
            "F_prev": np.tile(np.eye(3), (len(assignment) if self.options.secant else 0, 1, 1)),
        }
        if self.options.secant:  # reference interior positions and node -> point, per dof triple
            self._x_reference = x.copy()
            self._node_point = np.repeat(np.arange(len(assignment)), sizes // 3)
        for name, value in self._committed.items():
            setattr(self, name, value.copy())
        # where evaluate starts: the committed state, or after ``rebase`` a trial state of
        # this step (the tether choice stays the committed one: it switches only at commit;
        # the state one step before, SolverOptions.secant, changes only at commit too)
        self._start = {name: value.copy() for name, value in self._committed.items()
                       if name not in ("prefer_tether", "x_prev", "F_prev")}
        self.rebases = 0  # ``rebase`` calls since the last commit or rollback (0: evaluate starts from the committed state)

    @property
    def points(self) -> int:
        return len(self.network_of_point)

    def commit(self) -> None:
        """The last evaluation's state becomes the committed one (and the start)."""
        if self.options.secant:
            np.copyto(self.x_prev, self._committed["x"])
            np.copyto(self.F_prev, self._committed["F_last"])
        for name, value in self._committed.items():
            np.copyto(value, getattr(self, name))
        self._reset_start()

    def rollback(self) -> None:
        """Forget the trial state and any ``rebase``: the next evaluation starts from the
        committed state."""
        self._reset_start()
        self._restore()

    @property
    def rebased(self) -> bool:
        """Whether evaluate starts from a ``rebase`` (not the committed state)."""
        return self.rebases > 0

    @property
    def rebases_left(self) -> int:
        """How many more ``rebase`` calls SolverOptions.start allows in this load step."""
        return max(STARTS[self.options.start] - self.rebases, 0)

    def rebase(self) -> None:
        """Later evaluations start from the last one's state instead of the committed one,
        until ``commit`` or ``rollback`` (SolverOptions.start = "first_iterate": once per load
        step, "second_iterate": twice, so τ is a function of F for the rest of the step)."""
        for name, value in self._start.items():
            np.copyto(value, getattr(self, name))
        self.rebases += 1

    def _reset_start(self) -> None:
        for name, value in self._start.items():
            np.copyto(value, self._committed[name])
        self.rebases = 0

    def _sizes(self) -> dict[str, np.ndarray]:
        """Values per point of each committed field."""
        ones = np.ones(self.points, np.int64)
        ndof = np.diff(self.x_ptr)
        return {"x": ndof, "sens": 9 * ndof if self.options.predictor else 0 * ones,
                "F_last": 9 * ones, "has_sens": ones, "prefer_tether": ones,
                "tau_base": 9 * ones, "dtau_base": 81 * ones, "has_base": ones,
                "face_base": (9 if self.boundary_term else 0) * ones,
                "dface_base": (81 if self.boundary_term else 0) * ones,
                "x_prev": ndof if self.options.secant else 0 * ones, "F_prev": (9 if self.options.secant else 0) * ones}

    def committed_fields(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """The committed state per point: name -> (values per point, flat values)."""
        sizes = self._sizes()
        return {name: (sizes[name], value.reshape(-1).copy()) for name, value in self._committed.items()}

    def restore_fields(self, fields: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
        """Make ``fields`` (as ``committed_fields`` gives them) the committed and trial state."""
        for name, expected in self._sizes().items():
            sizes, flat = fields[name]
            if not np.array_equal(np.asarray(sizes), expected):
                raise ValueError(f"committed field {name!r} does not fit these networks (another library "
                                 "or placement)")
            committed = self._committed[name]
            committed.reshape(-1)[:] = np.asarray(flat, committed.dtype)
        self._reset_start()
        self._restore()

    def _restore(self) -> None:
        for name, value in self._committed.items():
            np.copyto(getattr(self, name), self._start.get(name, value))

    def barely_moved(self, F) -> np.ndarray:
        """Points whose F is within ``SolverOptions.skip_tol`` (largest component) of the F of
        their committed solve, which has a tangent: those ``solve`` may linearise."""
        if not self.options.skip_tol > 0:
            return np.zeros(self.points, np.bool_)
        dF = np.abs(np.asarray(F) - self._committed["F_last"]).reshape(self.points, 9).max(axis=1)
        return self._committed["has_base"] & (dF <= self.options.skip_tol)

    def evaluate(self, F):
        """(τ, dτ/dF, report) at F: ``solve`` with the tangent, failed points NaN (MicroscaleModel)."""
        tau, _, dtau, report = self.solve(F, tangent=True, raise_on_failure=False)
        return tau, dtau, report

    def balance(self) -> dict:
        """Nothing to balance: every point is solved here (NetworkSolver)."""
        return {}

    def solve(self, F, tangent: bool = False, raise_on_failure: bool = True, linearise=None):
        """τ (points, 3, 3), σ, dτ/dF (points, 3, 3, 3, 3) or None, Report.

        Points whose network did not converge get NaN stress; with ``raise_on_failure``
        a NetworkConvergenceError names them.  Points in ``linearise`` (a mask within
        ``barely_moved``, with a tangent asked for) are not solved: τ = τ_c + dτ/dF_c : (F − F_c)
        from their committed solve (``Report.linearised``)."""
        from fenicsfiber.networks import batch

        F = validate_deformation(F, self.points)
        self._restore()  # from the start (committed) state, whatever was evaluated since
        n = self.points
        tau = np.zeros((n, 3, 3))
        dtau = np.zeros((n, 81)) if tangent else np.zeros((n, 0))
        face = np.zeros((n, 9 if self.boundary_term else 0))
        dface = np.zeros((n, 81 if self.boundary_term and tangent else 0))
        skip = np.zeros(n, np.bool_) if linearise is None or not tangent else np.asarray(linearise, np.bool_)
        if skip.any():
            if not np.all(self.has_base[skip]):
                raise ValueError("only points with a committed solve (barely_moved) can be linearised")
            dF = (F - self.F_last).reshape(n, 9)[skip]
            # a value and its derivative along F, linearised from the committed solve
            pairs = [(tau, dtau, self.tau_base, self.dtau_base)]
            if self.boundary_term:
                pairs.append((face, dface, self.face_base, self.dface_base))
            for value, slope, base, base_slope in pairs:
                value[skip] = (base[skip].reshape(-1, 9) + np.einsum(
                    "pij,pj->pi", base_slope[skip].reshape(-1, 9, 9), dF)).reshape(value[skip].shape)
                slope[skip] = base_slope[skip]
        if self.options.secant and not self.rebased:
            self._secant_start(F, ~skip)
        report = Report(np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n), np.zeros(n, np.int64), skip)
        lib, opt = self.library, self.options
        batch.evaluate_batch(
            F, self.network_of_point, lib.node_ptr, lib.X, lib.node_dof, lib.fiber_ptr, lib.fibers, lib.L,
            lib.fiber_map, lib.dof_ptr, lib.colptr, lib.nnz_ptr, lib.rowidx, lib.rowptr, lib.rent_ptr,
            lib.rowcol, lib.rowoff, self.inv_a2, self.fibers.EfAf, self.fibers.B, opt.rtol, opt.atol,
            opt.stress_rtol, opt.tether, opt.fallback_tether, opt.max_iterations, self.x, self.x_ptr, self.sens, self.F_last,
            self.has_sens, opt.predictor, self.prefer_tether, tangent, tau, dtau, report.codes, report.iterations, report.residuals,
            report.saddle_escapes, ~skip, face, dface)
        bad = ~report.converged
        if tangent:  # the solved points' new linearisation base (committed with the state)
            solved = ~skip & ~bad
            self.tau_base[solved], self.dtau_base[solved], self.has_base[solved] = tau[solved], dtau[solved], True
            if self.boundary_term:
                self.face_base[solved], self.dface_base[solved] = face[solved], dface[solved]
        tau[bad] = np.nan
        if tangent:
            dtau[bad] = np.nan
        if raise_on_failure and bad.any():
            raise NetworkConvergenceError(report.failures)
        if self.boundary_term:
            from fenicsfiber.networks.boundary_term import boundary_term

            q, dq = boundary_term(face, dface if tangent else None, F, self.inv_a3[self.network_of_point])
            q[bad] = np.nan
            if tangent:
                dq[bad] = np.nan
            report.boundary_term = (q, dq)
        J = np.linalg.det(F)
        sigma = tau / J[:, None, None]
        return tau, sigma, (dtau.reshape(n, 3, 3, 3, 3) if tangent else None), report

    def _secant_start(self, F, solved) -> None:
        """SolverOptions.secant: move the start of the solved points along their last step,
        x += a (x_c − x_prev − (F_c − F_prev) X) with a = ⟨ΔF, ΔF_prev⟩ / |ΔF_prev|² clipped to
        [0, SECANT_MAX]; the kernel then adds the affine rest (F − F_c) X."""
        last = self.F_last - self.F_prev
        flat, now = last.reshape(self.points, 9), (F - self.F_last).reshape(self.points, 9)
        size = np.sum(flat * flat, axis=1)
        a = np.divide(np.sum(now * flat, axis=1), size, out=np.zeros(self.points), where=size > 0.0)
        a = np.where(solved, np.clip(a, 0.0, SECANT_MAX), 0.0)
        nodes = self._node_point
        affine = np.einsum("nij,nj->ni", last[nodes], self._x_reference.reshape(-1, 3))
        step = (self.x - self.x_prev).reshape(-1, 3) - affine
        self.x += (a[nodes, None] * step).reshape(-1)


#: The largest multiple of a network's last step that SolverOptions.secant extrapolates.
SECANT_MAX = 1.5


def validate_deformation(F, points: int) -> np.ndarray:
    F = np.ascontiguousarray(F, dtype=np.float64)
    if F.shape != (points, 3, 3):
        raise ValueError(f"F must have shape ({points}, 3, 3), got {F.shape}")
    if not np.all(np.isfinite(F)):
        raise ValueError("F must be finite")
    J = np.linalg.det(F)
    if np.any(J <= 0.0):
        raise ValueError(f"det F must be > 0, got min {J.min():.3e} at point {int(np.argmin(J))}")
    return F


def deformed_positions(model: NetworkModel, point: int, F) -> np.ndarray:
    """Current node positions (nondimensional) of the network at ``point`` under F."""
    lib = model.library
    k = model.network_of_point[point]
    n0, n1 = lib.node_ptr[k], lib.node_ptr[k + 1]
    X, dofs = lib.X[n0:n1], lib.node_dof[n0:n1]
    x = model.x[model.x_ptr[point]:model.x_ptr[point + 1]]
    pos = X @ np.asarray(F).T
    interior = dofs >= 0
    pos[interior] = x[dofs[interior][:, None] + np.arange(3)]
    return pos


def compile_kernels() -> str:
    """Compile (or load) the batch kernel with and without tangent, on a two-fiber
    network; returns numba's cache folder, where every later process finds them."""
    import os

    network = Network(np.array([[-0.5, 0.0, 0.0], [0.0, 0.1, 0.0], [0.5, 0.0, 0.0]]), np.array([[0, 1], [1, 2]]),
                      np.array([True, False, True]))
    model = NetworkModel(CompiledLibrary([network]), FiberParameters(1.0, 1.0, 0.01, 0.05), [0])
    F = np.array([[[1.01, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])
    for tangent in (False, True):
        model.solve(F, tangent=tangent, raise_on_failure=False)
    return os.environ.get("NUMBA_CACHE_DIR", "")
