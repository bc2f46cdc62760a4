"""Exceptions raised inside SNES callbacks, carried out of the solve as themselves.

petsc4py turns an exception raised in a Python callback (a plug-in model's error in the
residual, Ctrl-C or SIGTERM landing in a convergence test) into PETSc's error 101,
printed twice with PETSc's stack, and the run's message would be that.  A
``CallbackGuard`` keeps the exception instead, answers SNES so that it stops at its next
convergence test, and raises the exception again once SNES has returned.
"""

from __future__ import annotations

import numpy as np
from petsc4py import PETSc


class CallbackGuard:
    """``guard.residual(f)``, ``guard.jacobian(f)``, ``guard.convergence_test(f)`` and
    ``guard.precheck(f)`` wrap SNES callbacks; ``with guard.solving():`` around
    ``snes.solve`` raises what one of them raised."""

    def __init__(self):
        self.error = None

    def _wrap(self, callback, on_error):
        def call(*args):
            try:
                if self.error is not None:
                    return on_error(*args)
                return callback(*args)
            except BaseException as err:  # noqa: BLE001 - every one is raised again after the solve
                self.error = err
                return on_error(*args)

        return call

    def residual(self, callback):
        return self._wrap(callback, _poison_residual)

    def jacobian(self, callback):
        return self._wrap(callback, _identity_jacobian)

    def convergence_test(self, callback):
        return self._wrap(callback, _stop)

    def precheck(self, callback):
        return self._wrap(callback, lambda x, y: None)

    def solve(self, snes, x) -> None:
        """``snes.solve(None, x)``, raising the exception a callback raised, if any."""
        self.error = None
        try:
            snes.solve(None, x)
        except PETSc.Error as err:
            # a signal that reached a callback outside the guard: petsc4py chains its exception
            if err.__cause__ is None and self.error is None:
                raise
            self.error = self.error or err.__cause__
        if self.error is not None:
            error, self.error = self.error, None
            raise error


def _poison_residual(snes, x, b):
    b.set(np.nan)


def _identity_jacobian(snes, x, A, P):
    A.zeroEntries()
    A.shift(1.0)
    A.assemble()


def _stop(snes, it, norms):
    return PETSc.SNES.ConvergedReason.DIVERGED_USER
