"""The near-null space of elasticity on a P1 vector space, for algebraic multigrid."""

from __future__ import annotations

from petsc4py import PETSc


def rigid_body_modes(V) -> PETSc.NullSpace:
    """The six rigid-body motions of a P1 vector space (3 translations, 3 rotations),
    orthonormalised: the near-null space an algebraic multigrid preconditioner needs
    to coarsen elasticity well (with ``pc_type = gamg``)."""
    from dolfinx import la

    owned = V.dofmap.index_map.size_local
    x = V.tabulate_dof_coordinates()[:owned]
    modes = [la.vector(V.dofmap.index_map, V.dofmap.index_map_bs) for _ in range(6)]
    for mode in modes:
        mode.array[:] = 0.0
    for i in range(3):
        modes[i].array[:3 * owned].reshape(-1, 3)[:, i] = 1.0
    for k, (i, j) in enumerate(((0, 1), (1, 2), (2, 0))):  # rotation in the (i, j) plane
        rotation = modes[3 + k].array[:3 * owned].reshape(-1, 3)
        rotation[:, i], rotation[:, j] = -x[:, j], x[:, i]
    la.orthonormalize(modes)
    vectors = [PETSc.Vec().createWithArray(m.array[:3 * owned].copy(), bsize=3, comm=V.mesh.comm) for m in modes]
    return PETSc.NullSpace().create(vectors=vectors, comm=V.mesh.comm)
