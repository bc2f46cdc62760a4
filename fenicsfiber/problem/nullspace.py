"""The near-null space of elasticity on a P1 vector space, for algebraic multigrid."""

from __future__ import annotations

from petsc4py import PETSc


def rigid_body_modes(V) -> PETSc.NullSpace:
    """The six rigid-body motions of a P1 vector space (3 translations, 3 rotations),
    orthonormal, from PETSc's ``MatNullSpaceCreateRigidBody`` over the owned dofs'
    coordinates: the near-null space an algebraic multigrid preconditioner needs to
    coarsen elasticity well (with ``pc_type = gamg``)."""
    owned = V.dofmap.index_map.size_local
    x = V.tabulate_dof_coordinates()[:owned]
    coordinates = PETSc.Vec().createWithArray(x.ravel().copy(), bsize=3, comm=V.mesh.comm)
    try:
        return PETSc.NullSpace().createRigidBody(coordinates)
    finally:
        coordinates.destroy()
