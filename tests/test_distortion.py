"""det F of a trial displacement against closed forms."""

import numpy as np
import pytest
from dolfinx import fem, mesh as dmesh
from mpi4py import MPI

from fenicsfiber.problem.distortion import CRUSHED_J, VolumeChange


@pytest.fixture(scope="module")
def space():
    domain = dmesh.create_box(MPI.COMM_WORLD, [[0, 0, 0], [2.0, 1.0, 1.0]], [4, 2, 2], dmesh.CellType.hexahedron)
    return fem.functionspace(domain, ("Lagrange", 1, (3,)))


def test_uniform_stretch_gives_its_volume_ratio_everywhere(space):
    u = fem.Function(space)
    u.interpolate(lambda X: np.vstack([0.3 * X[0], -0.2 * X[1], 0.1 * X[2]]))
    volume = VolumeChange(space, 2)
    volume.set_trial(u.x.petsc_vec)
    worst, where = volume.worst()
    assert worst == pytest.approx(1.3 * 0.8 * 1.1, rel=1e-12)
    assert "min det F = 1.14" in where and "crushed" not in volume.describe()


def test_the_most_compressed_cell_is_named_and_a_step_is_subtracted(space):
    """u_x = −0.225 x² at the nodes: P1 interpolation makes ∂u_x/∂x = −0.225 (x₀ + x₁) in
    a cell [x₀, x₁], so det F is 1 − 0.225·3.5 = 0.2125 throughout the cells at x ∈ [1.5, 2]
    (centres at x = 1.75), crushed below CRUSHED_J; the trial 0 − step with step = −u is u."""
    u = fem.Function(space)
    u.interpolate(lambda X: np.vstack([-0.225 * X[0] ** 2, 0 * X[0], 0 * X[0]]))
    u.x.petsc_vec.scale(-1.0)
    volume = VolumeChange(space, 2)
    zero = fem.Function(space)  # held: its vector's memory is the Function's
    volume.set_trial(zero.x.petsc_vec, u.x.petsc_vec)
    worst, where = volume.worst()
    assert worst == pytest.approx(0.2125, rel=1e-12) and worst < CRUSHED_J
    assert "in the cell centred at (1.75," in where
    assert volume.describe().startswith(where) and "crushed below 0.25" in volume.describe()
