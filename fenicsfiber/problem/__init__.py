"""Quasi-static hyperelastic problems driven by PETSc SNES with load stepping."""

from fenicsfiber.environment import check_dolfinx

check_dolfinx()  # one clear line, not an ImportError deep inside

from fenicsfiber.problem.hyperelastic import HyperelasticProblem, default_parameters
from fenicsfiber.problem.load_stepping import LoadStepResult, solve_load_path

__all__ = ["HyperelasticProblem", "default_parameters", "LoadStepResult", "solve_load_path"]
