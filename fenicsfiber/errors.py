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


class PluginError(SceneError):
    """A plug-in microscale model broke its contract (``MicroscaleModel``) or raised; the
    message names the model, what it returned or raised, and where."""


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's time limit, ``kill``): handled as Ctrl-C is, the last
    checkpoint kept, with an exit code of its own."""
