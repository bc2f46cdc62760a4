"""Rank 0 acts, every rank learns the outcome: the one helper for it.

A step that only rank 0 does (writing files, reading saved results, the report's
pictures) must end alike on every rank: with its result everywhere, or with its error
raised everywhere, as the same kind of exception, so that the CLI ends every rank with
the same exit code instead of leaving the others waiting in a collective call.  The
network service (``coupling.network_sharing``) sends rank 0's error to the ranks it
leaves the same way.
"""

from __future__ import annotations

from fenicsfiber.errors import ConvergenceError, PluginError, SceneError, Terminated


def described(err: BaseException) -> tuple[str, str, tuple]:
    """(kind, message, details) of ``err`` in the kinds the CLI tells apart (picklable)."""
    if isinstance(err, PluginError):
        return "plugin", str(err), ()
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


def rebuilt(kind: str, message: str, details: tuple) -> BaseException:
    """The exception ``described`` describes, as another rank raises it."""
    if kind == "plugin":
        return PluginError(message)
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


def on_rank0(comm, action, *args):
    """``action(*args)`` on rank 0 alone; its result (picklable) on every rank, or its
    exception raised on every rank (rank 0's own, the others' rebuilt).  Collective."""
    outcome = error = None
    if comm.rank == 0:
        try:
            outcome = ("done", action(*args))
        except BaseException as err:  # noqa: BLE001 - every kind reaches every rank
            error = err
            outcome = ("failed", described(err))
    outcome = comm.bcast(outcome, root=0)
    if outcome[0] == "failed":
        if error is not None:
            raise error
        raise rebuilt(*outcome[1])
    return outcome[1]
