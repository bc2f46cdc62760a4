"""Exceptions shared across the package."""


class SceneError(ValueError):
    """A scene (or a model parameter) failed validation; the message names the field."""


class ConvergenceError(RuntimeError):
    """The nonlinear solver failed even after cutting the load increment back.

    ``last_converged_load`` is the load factor of the last converged state, which is
    the state left in the problem's displacement field.
    """

    def __init__(self, message: str, last_converged_load: float):
        super().__init__(message)
        self.last_converged_load = last_converged_load
