# mpi4py before dolfinx/petsc4py, or libmpi is not found.
import mpi4py.MPI  # noqa: F401
import os
from pathlib import Path

import pytest

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
from mpi4py import MPI  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def comm():
    return MPI.COMM_WORLD


@pytest.fixture
def shared_tmp(tmp_path):
    """One temporary folder for all ranks (rank 0's)."""
    return Path(MPI.COMM_WORLD.bcast(str(tmp_path), root=0))


def affine(F):
    """Interpolation callback for u = (F − I) X."""
    import numpy as np

    G = np.asarray(F) - np.eye(3)
    return lambda X: G @ X


def no_dirichlet(V):
    return [], lambda load_factor: None


def clean_env():
    """The environment without the launcher's PMI/MPI variables: a child Python that
    inherits them from mpirun tries to join the parent's job and hangs."""
    prefixes = ("PMI_", "PMIX_", "MPI", "HYDRA", "OMPI_")
    return {k: v for k, v in os.environ.items() if not k.startswith(prefixes)}
