"""Networks dealt round-robin over the ranks, the macro problem on rank 0 alone
(``[network] parallel = "round_robin"``, the default): results independent of the rank
count, bit for bit.

With the mesh partitioned (``"partition"``) each rank assembles its cells and
solves their networks, and a 2-rank run sums the macro residual in another order than a
1-rank run: round-off that the floppy growth networks amplify, through their non-unique
equilibria, to ~1e-5 in ū_FA (docs/studies/deterministic_parallel.md).  Here rank 0 solves
the macro problem exactly as a 1-rank run does, on the whole mesh, and only the network
solves, which are independent point by point, run everywhere: Gauss point p (rank 0's
numbering, that of a 1-rank run) is solved by rank p mod size, from its own state, with
the same code.  The networks' work is spread evenly whatever the partition would have
given, and the macro assembly and linear solve (a few per cent of a fiber run) are
serial.

Rank 0 holds a ``SharedNetworkModel``, which is a ``NetworkSolver``
(``fenicsfiber.problem.protocols``) to the coupling and the analysis as NetworkModel is; each call goes to every rank's ``NetworkShare`` (rank 0's included) as one
broadcast command and comes back as one gather.  The other ranks run ``serve_networks``
until rank 0 ends the run (``NetworkService``), and end with rank 0's error if it had one.
"""

from __future__ import annotations

import time
import traceback

import numpy as np

from fenicsfiber.errors import Terminated
from fenicsfiber.networks.model import NetworkConvergenceError, NetworkModel, Report, SolverOptions
from fenicsfiber.parallel import described, rebuilt

def share_points(rank: int, size: int, points: int) -> np.ndarray:
    """The points rank ``rank`` of ``size`` solves: every ``size``-th, from ``rank`` on."""
    return np.arange(rank, points, size)


class NetworkShare:
    """One rank's share of the points: every ``size``-th, from ``rank`` on, as a NetworkModel.
    Rank 0's ``SharedNetworkModel`` calls its methods on every rank (``_call``); each
    takes and returns whole-problem arrays cut to and from the share."""

    def __init__(self, rank: int, size: int, library, fibers, network_of_point, options, boundary_term=False):
        self.mine = share_points(rank, size, len(network_of_point))
        self.model = NetworkModel(library, fibers, np.asarray(network_of_point)[self.mine], options, boundary_term)

    def solve(self, F, tangent, linearise):
        started = time.perf_counter()
        tau, _, dtau, report = self.model.solve(F[self.mine], tangent, raise_on_failure=False,
                                                linearise=None if linearise is None else linearise[self.mine])
        return tau, dtau, report, time.perf_counter() - started

    def barely_moved(self, F):
        return self.model.barely_moved(F[self.mine])

    def commit(self):
        self.model.commit()

    def rollback(self):
        self.model.rollback()

    def rebase(self):
        self.model.rebase()

    def set_options(self, options):
        self.model.options = options

    def committed_fields(self):
        return self.model.committed_fields()

    def restore_fields(self, fields):
        self.model.restore_fields({name: _split(self.mine, *value) for name, value in fields.items()})

    def x(self):
        return self.model.x


#: The share's methods that leave the positions as they were (``SharedNetworkModel.x`` is kept).
_READING = (NetworkShare.x, NetworkShare.barely_moved, NetworkShare.committed_fields)


class SharedNetworkModel:
    """Rank 0's NetworkModel whose points are solved on every rank (``NetworkShare``)."""

    def __init__(self, comm, library, fibers, network_of_point, options, boundary_term=False):
        self.comm, self.library, self.fibers = comm, library, fibers
        self.network_of_point = np.asarray(network_of_point, np.int64)
        self._options = options or SolverOptions()
        self.boundary_term = bool(boundary_term)
        self.shares = [share_points(rank, comm.size, self.points) for rank in range(comm.size)]  # points by rank
        self._call(_start, library, fibers, self.network_of_point, self._options, self.boundary_term)
        sizes = library.ndof[self.network_of_point]
        self.x_ptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._x = None  # the points' interior positions, gathered when first read after a change
        self.rank_seconds = np.zeros(comm.size)  # each rank's seconds in its share's evaluations

    # --- the calls, on every rank ---------------------------------------------
    def _call(self, method, *args):
        """Call the NetworkShare ``method`` (the function itself, or ``_start``) on every
        rank's share; the answers by rank (rank 0's own included); a share that raised
        raises here, naming its rank."""
        self.comm.bcast((method, args), root=0)
        if method is _start:
            self._local, answer = _start(0, self.comm.size, args)
        else:
            answer = _answer(self._local, method, args)
        answers = self.comm.gather(answer, root=0)  # also after a failure here: the others wait in it
        failures = [(rank, value) for rank, value in enumerate(answers) if isinstance(value, ShareFailure)]
        if any(value.terminated for _, value in failures):
            raise Terminated  # SIGTERM reached a rank in its share: the run ends as terminated
        if any(value.interrupted for _, value in failures):
            raise KeyboardInterrupt  # Ctrl-C reached a rank in its share: the run ends as interrupted
        for rank, value in failures:
            raise RuntimeError(f"network share of rank {rank} failed: {value.message}\n{value.trace}")
        if method not in _READING:
            self._x = None
        return answers

    # --- NetworkModel ---------------------------------------------------------
    @property
    def points(self) -> int:
        return len(self.network_of_point)

    @property
    def options(self):
        return self._options

    @options.setter
    def options(self, options) -> None:
        self._call(NetworkShare.set_options, options)
        self._options = options

    @property
    def rebases_left(self) -> int:
        # every share steps through the same calls: rank 0's counts the rebases of all
        return self._local.model.rebases_left

    def rebase(self) -> None:
        self._call(NetworkShare.rebase)

    def commit(self) -> None:
        self._call(NetworkShare.commit)

    def rollback(self) -> None:
        self._call(NetworkShare.rollback)

    def barely_moved(self, F) -> np.ndarray:
        out = np.zeros(self.points, np.bool_)
        for mine, part in zip(self.shares, self._call(NetworkShare.barely_moved, np.asarray(F))):
            out[mine] = part
        return out

    def evaluate(self, F):
        """(τ, dτ/dF, report) at F (MicroscaleModel), as NetworkModel.evaluate."""
        tau, _, dtau, report = self.solve(F, tangent=True, raise_on_failure=False)
        return tau, dtau, report

    def balance(self) -> dict:
        """Max/mean over the ranks of their seconds in the network kernel and of their points."""
        seconds, points = self.rank_seconds, np.array([len(share) for share in self.shares])
        return {"network_kernel_imbalance": float(seconds.max() / seconds.mean()) if seconds.mean() > 0 else 1.0,
                "network_points_imbalance": float(points.max() / points.mean()) if points.sum() > 0 else 1.0}

    def solve(self, F, tangent: bool = False, raise_on_failure: bool = True, linearise=None):
        F = np.ascontiguousarray(F, dtype=np.float64)
        n = self.points
        tau = np.empty((n, 3, 3))
        dtau = np.empty((n, 3, 3, 3, 3)) if tangent else None
        report = Report(np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n), np.empty(n, np.int64),
                        np.empty(n, np.bool_))
        lin = None if linearise is None else np.asarray(linearise, np.bool_)
        if self.boundary_term:
            report.boundary_term = (np.empty((n, 3)), np.empty((n, 3, 3, 3)) if tangent else None)
        for rank, (mine, (t, dt, part, seconds)) in enumerate(zip(self.shares, self._call(NetworkShare.solve, F, tangent,
                                                                                              lin))):
            tau[mine] = t
            if tangent:
                dtau[mine] = dt
            for name in ("codes", "iterations", "residuals", "saddle_escapes", "linearised"):
                getattr(report, name)[mine] = getattr(part, name)
            if self.boundary_term:
                for whole, share in zip(report.boundary_term, part.boundary_term):
                    if whole is not None:
                        whole[mine] = share
            self.rank_seconds[rank] += seconds
        if raise_on_failure and not report.converged.all():
            raise NetworkConvergenceError(report.failures)
        return tau, tau / np.linalg.det(F)[:, None, None], dtau, report

    def committed_fields(self) -> dict:
        parts = self._call(NetworkShare.committed_fields)
        return {name: _merge(self.points, [(mine, *part[name]) for mine, part in zip(self.shares, parts)])
                for name in parts[0]}

    def restore_fields(self, fields) -> None:
        self._call(NetworkShare.restore_fields, fields)

    @property
    def x(self) -> np.ndarray:
        """Every point's interior positions (the last evaluation's), as NetworkModel.x."""
        if self._x is None:
            sizes = np.diff(self.x_ptr)
            parts = self._call(NetworkShare.x)
            self._x = _merge(self.points, [(mine, sizes[mine], x) for mine, x in zip(self.shares, parts)])[1]
        return self._x


class ShareFailure:
    """What a rank answers instead when its share raised (or was interrupted: Ctrl-C)."""

    def __init__(self, err: BaseException):
        self.message = f"{type(err).__name__}: {err}"
        self.trace = traceback.format_exc()
        self.interrupted = isinstance(err, KeyboardInterrupt)
        self.terminated = isinstance(err, Terminated)


def _start(rank: int, size: int, args):
    """(this rank's NetworkShare, None), or (None, the ShareFailure to answer)."""
    try:
        return NetworkShare(rank, size, *args), None
    except Exception as err:  # noqa: BLE001 - told to rank 0
        return None, ShareFailure(err)


def _stop(error):
    """The command that ends ``serve_networks`` (with rank 0's error, if any)."""


def _answer(share, method, args):
    try:
        return method(share, *args)
    # told to rank 0, which ends the run on every rank; Ctrl-C too: raised here, it would leave
    # rank 0 waiting in the gather for this rank's answer
    except (Exception, KeyboardInterrupt) as err:  # noqa: BLE001
        return ShareFailure(err)


def _merge(points: int, parts) -> tuple[np.ndarray, np.ndarray]:
    """(values per point, flat values) in global point order from each share's
    (its points, values per point, flat values)."""
    sizes = np.zeros(points, np.int64)
    for mine, per_point, _ in parts:
        sizes[mine] = per_point
    starts = np.concatenate([[0], np.cumsum(sizes)])
    flat = np.empty(starts[-1], parts[0][2].dtype)
    for mine, per_point, values in parts:
        flat[_places(starts, mine, np.asarray(per_point))] = values
    return sizes, flat


def _split(mine, sizes, flat) -> tuple[np.ndarray, np.ndarray]:
    """A share's (values per point, flat values) out of global ones (``_merge``'s inverse)."""
    sizes = np.asarray(sizes, np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)])
    return sizes[mine], np.asarray(flat)[_places(starts, mine, sizes[mine])]


def _places(starts, mine, per_point) -> np.ndarray:
    """Positions in the global flat array of a share's flat values."""
    local = np.concatenate([[0], np.cumsum(per_point)])[:-1]
    return np.repeat(starts[mine] - local, per_point) + np.arange(int(np.sum(per_point)))


def serve_networks(comm) -> None:
    """On a rank other than 0: answer rank 0's network commands until it ends the run;
    then raise its error, if it had one, so that every rank ends alike."""
    share = None
    while True:
        method, args = comm.bcast(None, root=0)
        if method is _stop:
            if args[0] is not None:
                raise rebuilt(*args[0])
            return
        if method is _start:
            share, answer = _start(comm.rank, comm.size, args)
        else:
            answer = _answer(share, method, args)
        comm.gather(answer, root=0)


class NetworkService:
    """On rank 0, around a run whose networks are shared (``with NetworkService(comm) as
    service: … service.model(...)``): at its end the other ranks' ``serve_networks``
    returns, or raises the run's error."""

    def __init__(self, comm):
        self.comm = comm

    def model(self, library, fibers, network_of_point, options, boundary_term=False) -> SharedNetworkModel:
        return SharedNetworkModel(self.comm, library, fibers, network_of_point, options, boundary_term)

    def __enter__(self):
        return self

    def __exit__(self, kind, err, tb):
        self.comm.bcast((_stop, (None if err is None else described(err),)), root=0)
        return False


