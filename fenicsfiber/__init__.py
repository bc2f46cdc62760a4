"""fenicsfiber: multiscale fiber-network and continuum models of a cell pulling on a gel.

Units throughout: length in µm, force in nN, stress in kPa (= nN/µm²).
"""

# mpi4py must be imported before dolfinx/petsc4py, or libmpi is not found
# with the dolfinx-solver-real wheel.
try:
    import mpi4py.MPI  # noqa: F401
except ImportError:  # the network kernels run without it; fenicsfiber.environment says what is missing
    pass

__version__ = "0.1.0"
