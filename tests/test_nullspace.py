"""The rigid-body near-null space handed to algebraic multigrid: six orthonormal modes
that the assembled linear-elastic stiffness maps to zero."""

import numpy as np
import ufl
from dolfinx import fem, mesh
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI

from fenicsfiber.problem.nullspace import rigid_body_modes


def test_rigid_body_modes_are_orthonormal_and_in_the_stiffness_kernel():
    domain = mesh.create_box(MPI.COMM_WORLD, [[0.0, 0.0, 0.0], [3.0, 2.0, 1.0]], [4, 3, 2],
                             cell_type=mesh.CellType.hexahedron)
    V = fem.functionspace(domain, ("Lagrange", 1, (3,)))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    eps = ufl.sym(ufl.grad(u))
    stiffness = fem.form((2.0 * ufl.inner(eps, ufl.sym(ufl.grad(v))) + ufl.div(u) * ufl.div(v)) * ufl.dx)
    K = fem_petsc.assemble_matrix(stiffness)  # no boundary conditions: six zero-energy motions
    K.assemble()
    space = rigid_body_modes(V)
    modes = space.getVecs()
    assert len(modes) == 6
    gram = np.array([[a.dot(b) for b in modes] for a in modes])
    assert np.allclose(gram, np.eye(6), atol=1e-12)
    assert space.test(K)  # PETSc's own check: K m = 0 for every mode
    image = K.createVecLeft()
    # independent of PETSc's tolerance: against a deformation mode of the same norm
    x = V.tabulate_dof_coordinates()[:V.dofmap.index_map.size_local]
    stretch = image.duplicate()
    stretch.array[:] = (x * [1.0, 0.0, 0.0]).ravel()
    stretch.scale(1.0 / stretch.norm())
    K.mult(stretch, image)
    deformation = image.norm()
    for mode in modes:
        K.mult(mode, image)
        assert image.norm() <= 1e-12 * deformation
    for obj in (K, image, stretch, space):
        obj.destroy()
