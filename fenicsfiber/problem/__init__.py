"""Quasi-static hyperelastic problems driven by PETSc SNES with load stepping."""

from fenicsfiber.problem.hyperelastic import HyperelasticProblem, default_parameters
from fenicsfiber.problem.load_stepping import LoadStepResult, solve_load_path

__all__ = ["HyperelasticProblem", "default_parameters", "LoadStepResult", "solve_load_path"]
