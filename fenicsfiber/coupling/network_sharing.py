"""Networks dealt round-robin over the ranks, the macro problem on rank 0 alone
(``[network] parallel = "round_robin"``, the default): results independent of the rank
count, bit for bit.

With the mesh partitioned (``"partition"``, the default) each rank assembles its cells and
solves their networks, and a 2-rank run sums the macro residual in another order than a
1-rank run: round-off that the floppy growth networks amplify, through their non-unique
equilibria, to ~1e-5 in ū_FA (README, "Deterministic micro states").  Here rank 0 solves
the macro problem exactly as a 1-rank run does, on the whole mesh, and only the network
solves, which are independent point by point, run everywhere: Gauss point p (rank 0's
numbering, that of a 1-rank run) is solved by rank p mod size, from its own state, with
the same code.  The networks' work is spread evenly whatever the partition would have
given, and the macro assembly and linear solve (a few per cent of a fiber run) are
serial.

Rank 0 holds a ``SharedNetworkModel``, which is a NetworkModel to the coupling and
the analysis; each call goes to every rank's ``NetworkShare`` (rank 0's included) as one
broadcast command and comes back as one gather.  The other ranks run ``serve_networks``
until rank 0 ends the run (``NetworkService``), and end with rank 0's error if it had one.
"""

from __future__ import annotations

import time
import traceback

import numpy as np

from fenicsfiber.errors import ConvergenceError, SceneError, Terminated
from fenicsfiber.networks.model import NetworkConvergenceError, NetworkModel, Report, SolverOptions

def share_points(rank: int, size: int, points: int) -> np.ndarray:
    """The points rank ``rank`` of ``size`` solves: every ``size``-th, from ``rank`` on."""
    return np.arange(rank, points, size)


class NetworkShare:
    """One rank's share of the points: every ``size``-th, from ``rank`` on, as a NetworkModel."""

    def __init__(self, rank: int, size: int, library, fibers, network_of_point, options):
        self.mine = share_points(rank, size, len(network_of_point))
        self.model = NetworkModel(library, fibers, np.asarray(network_of_point)[self.mine], options)

    def apply(self, command: str, args: tuple):
        model = self.model
        if command == "evaluate":
            F, tangent, linearise = args
            started = time.perf_counter()
            tau, _, dtau, report = model.evaluate(F[self.mine], tangent, raise_on_failure=False,
                                                  linearise=None if linearise is None else linearise[self.mine])
            return tau, dtau, report, time.perf_counter() - started
        if command == "barely_moved":
            return model.barely_moved(args[0][self.mine])
        if command in ("commit", "rollback", "rebase"):
            return getattr(model, command)()
        if command == "options":
            model.options = args[0]
            return None
        if command == "committed_fields":
            return model.committed_fields()
        if command == "restore_fields":
            return model.restore_fields({name: _split(self.mine, *value) for name, value in args[0].items()})
        if command == "x":
            return model.x
        raise ValueError(f"unknown network command {command!r}")


class SharedNetworkModel:
    """Rank 0's NetworkModel whose points are solved on every rank (``NetworkShare``)."""

    def __init__(self, comm, library, fibers, network_of_point, options):
        self.comm, self.library, self.fibers = comm, library, fibers
        self.network_of_point = np.asarray(network_of_point, np.int64)
        self._options = options or SolverOptions()
        self.shares = [share_points(rank, comm.size, self.points) for rank in range(comm.size)]  # points by rank
        self._call("start", library, fibers, self.network_of_point, self._options)
        sizes = library.ndof[self.network_of_point]
        self.x_ptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._x = None  # the points' interior positions, gathered when first read after a change
        self.rank_seconds = np.zeros(comm.size)  # each rank's seconds in its share's evaluations

    # --- the calls, on every rank ---------------------------------------------
    def _call(self, command: str, *args):
        """Run ``command`` on every rank's share; the answers by rank (rank 0's own
        included); a share that raised raises here, naming its rank."""
        self.comm.bcast((command, args), root=0)
        if command == "start":
            self._local, answer = _start(0, self.comm.size, args)
        else:
            answer = _answer(self._local, command, args)
        answers = self.comm.gather(answer, root=0)  # also after a failure here: the others wait in it
        failures = [(rank, value) for rank, value in enumerate(answers) if isinstance(value, ShareFailure)]
        if any(value.terminated for _, value in failures):
            raise Terminated  # SIGTERM reached a rank in its share: the run ends as terminated
        if any(value.interrupted for _, value in failures):
            raise KeyboardInterrupt  # Ctrl-C reached a rank in its share: the run ends as interrupted
        for rank, value in failures:
            raise RuntimeError(f"network share of rank {rank} failed: {value.message}\n{value.trace}")
        if command not in ("x", "barely_moved", "committed_fields"):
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
        self._call("options", options)
        self._options = options

    @property
    def rebases_left(self) -> int:
        # every share steps through the same calls: rank 0's counts the rebases of all
        return self._local.model.rebases_left

    def rebase(self) -> None:
        self._call("rebase")

    def commit(self) -> None:
        self._call("commit")

    def rollback(self) -> None:
        self._call("rollback")

    def barely_moved(self, F) -> np.ndarray:
        out = np.zeros(self.points, np.bool_)
        for mine, part in zip(self.shares, self._call("barely_moved", np.asarray(F))):
            out[mine] = part
        return out

    def evaluate(self, F, tangent: bool = False, raise_on_failure: bool = True, linearise=None):
        F = np.ascontiguousarray(F, dtype=np.float64)
        n = self.points
        tau = np.empty((n, 3, 3))
        dtau = np.empty((n, 3, 3, 3, 3)) if tangent else None
        report = Report(np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n), np.empty(n, np.int64),
                        np.empty(n, np.bool_))
        lin = None if linearise is None else np.asarray(linearise, np.bool_)
        for rank, (mine, (t, dt, part, seconds)) in enumerate(zip(self.shares, self._call("evaluate", F, tangent,
                                                                                              lin))):
            tau[mine] = t
            if tangent:
                dtau[mine] = dt
            for name in ("codes", "iterations", "residuals", "saddle_escapes", "linearised"):
                getattr(report, name)[mine] = getattr(part, name)
            self.rank_seconds[rank] += seconds
        if raise_on_failure and not report.converged.all():
            raise NetworkConvergenceError(report.failures)
        return tau, tau / np.linalg.det(F)[:, None, None], dtau, report

    def committed_fields(self) -> dict:
        parts = self._call("committed_fields")
        return {name: _merge(self.points, [(mine, *part[name]) for mine, part in zip(self.shares, parts)])
                for name in parts[0]}

    def restore_fields(self, fields) -> None:
        self._call("restore_fields", fields)

    @property
    def x(self) -> np.ndarray:
        """Every point's interior positions (the last evaluation's), as NetworkModel.x."""
        if self._x is None:
            sizes = np.diff(self.x_ptr)
            parts = self._call("x")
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


def _answer(share, command, args):
    try:
        return share.apply(command, args)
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
        command, args = comm.bcast(None, root=0)
        if command == "stop":
            if args[0] is not None:
                raise _remote_error(*args[0])
            return
        if command == "start":
            share, answer = _start(comm.rank, comm.size, args)
        else:
            answer = _answer(share, command, args)
        comm.gather(answer, root=0)


class NetworkService:
    """On rank 0, around a run whose networks are shared (``with NetworkService(comm) as
    service: … service.model(...)``): at its end the other ranks' ``serve_networks``
    returns, or raises the run's error."""

    def __init__(self, comm):
        self.comm = comm

    def model(self, library, fibers, network_of_point, options) -> SharedNetworkModel:
        return SharedNetworkModel(self.comm, library, fibers, network_of_point, options)

    def __enter__(self):
        return self

    def __exit__(self, kind, err, tb):
        self.comm.bcast(("stop", (None if err is None else _told(err),)), root=0)
        return False


def _told(err: BaseException) -> tuple:
    """Rank 0's error as the other ranks rebuild it (``_remote_error``): of the kinds the
    CLI tells apart by exit code, so that every rank ends with rank 0's."""
    if isinstance(err, SceneError):
        return "scene", str(err), ()
    if isinstance(err, ConvergenceError):
        return "convergence", str(err), (err.last_converged_load,)
    if isinstance(err, Terminated):
        return "terminate", "", ()
    if isinstance(err, KeyboardInterrupt):
        return "interrupt", "", ()
    if isinstance(err, OSError):
        return "os", str(err), (err.errno, err.strerror, err.filename)
    return "other", f"{type(err).__name__}: {err}", ()


def _remote_error(kind: str, message: str, details: tuple) -> BaseException:
    if kind == "scene":
        return SceneError(message)
    if kind == "convergence":
        return ConvergenceError(message, *details)
    if kind == "terminate":
        return Terminated()
    if kind == "interrupt":
        return KeyboardInterrupt()
    if kind == "os":
        errno, strerror, filename = details
        return OSError(errno, strerror, filename) if errno is not None else OSError(message)
    return RuntimeError(f"rank 0 failed: {message}")
