"""Ctrl-C (SIGINT) and SIGTERM: the run ends as interrupted or terminated on every rank.

A signal reaches each rank at its own moment.  Raised at once inside a parallel Newton
solve, it would stop one rank's SNES while the others wait for it in a collective call
(seen: a 2-rank run hung after SIGTERM, both ranks spinning in MPI).  So inside a solve
(``deferred``) a signal is only remembered, and ``raise_pending`` — called by every rank
at the same points, each Newton iteration's convergence test and the end of the solve —
raises it on every rank together if it reached any.  Outside a solve it is raised at
once, as Python does.  A second signal while one is pending is raised at once (a way
out of a solve that never reaches its next test).
"""

from __future__ import annotations

import contextlib
import signal

from fenicsfiber.errors import Terminated

_deferring = 0
_pending = 0  # the signal number received while deferring, 0 if none


def _exception(signum: int) -> BaseException:
    return Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def handler(signum, frame) -> None:
    """The signal handler the CLI installs for SIGINT and SIGTERM."""
    global _pending
    if _deferring and not _pending:
        _pending = signum
        return
    raise _exception(signum)


@contextlib.contextmanager
def deferred():
    """Within the block a signal is remembered, not raised (``raise_pending`` raises it)."""
    global _deferring
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1


def raise_pending(comm) -> None:
    """Collective: raise the remembered signal on every rank if any rank got one (SIGTERM
    over SIGINT)."""
    from mpi4py import MPI

    global _pending
    received = comm.allreduce(_pending, op=MPI.MAX)
    if received:
        _pending = 0
        raise _exception(received)
