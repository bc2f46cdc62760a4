"""The loads and supports of a whole cell on a 3D gel (``mesh.cell_gel``; µm, nN).

Each focal adhesion is a square patch of the top surface (side ``size``, axes-aligned)
pulling towards its cell's centre with its force, shared equally by the nodes of the
full block's top surface inside the patch.  Where the model keeps only x ≥ 0 or y ≥ 0
of a symmetric layout, a node on such a symmetry plane carries half its full-block
load (and a corner node a quarter): the reduced model's equations at that node are
half of the full block's, so both give the same displacement.  The bottom is fixed; the
side faces are fixed or free; a symmetry plane holds the normal component only.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from fenicsfiber.errors import SceneError
from fenicsfiber.mesh.cell_gel import CELL_GEL_TAGS


@dataclasses.dataclass(frozen=True)
class Adhesion:
    centre: tuple[float, float]  # µm, on the top surface
    force: tuple[float, float]  # nN, in the surface's plane
    size: float  # µm, the patch's side
    cell: int = 0


def ring(centre, radii, count: int, force: float, size: float, cell: int = 0) -> list[Adhesion]:
    """``count`` adhesions on the ellipse of semi-axes ``radii`` round ``centre`` (the
    first on its x axis), each pulling towards the centre with ``force`` nN."""
    angles = 2.0 * np.pi * np.arange(count) / count
    offsets = np.column_stack([radii[0] * np.cos(angles), radii[1] * np.sin(angles)])
    offsets[np.abs(offsets) < 1e-12 * max(radii)] = 0.0  # on an axis exactly (the symmetry test compares)
    return at_offsets(centre, offsets, np.full(count, force), size, cell)


def at_offsets(centre, offsets, forces, size: float, cell: int = 0) -> list[Adhesion]:
    """Adhesions at ``offsets`` (µm) from ``centre``, each pulling towards it."""
    adhesions = []
    for (dx, dy), f in zip(np.asarray(offsets, float), np.asarray(forces, float)):
        r = np.hypot(dx, dy)
        if r == 0.0:
            raise SceneError(f"an adhesion at the cell's centre {tuple(centre)} µm has no direction to pull in")
        adhesions.append(Adhesion((centre[0] + dx, centre[1] + dy), (-f * dx / r, -f * dy / r), size, cell))
    return adhesions


def _mirror(a: Adhesion, axis: int) -> tuple:
    c, f = list(a.centre), list(a.force)
    c[axis], f[axis] = -c[axis], -f[axis]
    return tuple(c), tuple(f)


def symmetry_planes(adhesions: list[Adhesion], tol: float) -> tuple[bool, bool]:
    """Whether the layout is its own mirror image under x → −x, and under y → −y."""
    def matches(b: Adhesion, centre, force) -> bool:
        scale = max(np.hypot(*force), 1e-300)
        return (np.allclose(b.centre, centre, rtol=0.0, atol=tol)
                and np.allclose(b.force, force, rtol=0.0, atol=1e-9 * scale))

    def symmetric(axis):
        return all(any(matches(b, *_mirror(a, axis)) and b.size == a.size for b in adhesions) for a in adhesions)

    return symmetric(0), symmetric(1)


def check_layout(adhesions: list[Adhesion], lateral_size: float) -> None:
    """Adhesions inside the gel's top, not overlapping, and their forces in balance."""
    half = 0.5 * lateral_size
    for k, a in enumerate(adhesions):
        reach = max(abs(a.centre[0]), abs(a.centre[1])) + 0.5 * a.size
        if reach >= half:
            raise SceneError(f"adhesion {k} of cell {a.cell} at {_at(a)} reaches {reach:.4g} µm from the block's "
                             f"centre, beyond its edge at geometry.lateral_size/2 = {half:.4g} µm: make the gel "
                             "wider or the cell smaller")
    for i, a in enumerate(adhesions):
        for j in range(i + 1, len(adhesions)):
            b = adhesions[j]
            if all(abs(a.centre[d] - b.centre[d]) < 0.5 * (a.size + b.size) for d in (0, 1)):
                raise SceneError(f"adhesions {i} (cell {a.cell}, at {_at(a)}) and {j} (cell {b.cell}, at {_at(b)}) "
                                 f"overlap (side {a.size:g} µm): fewer adhesions, smaller ones or a larger cell")
    net = np.sum([a.force for a in adhesions], axis=0)
    total = np.sum([np.hypot(*a.force) for a in adhesions])
    if np.hypot(*net) > 1e-9 * total:
        raise SceneError(f"the adhesions' forces sum to ({net[0]:.4g}, {net[1]:.4g}) nN, not zero: a contractile "
                         "cell pulls on the gel with no net force (balance the positions or the forces)")


def _at(a: Adhesion) -> str:
    return f"({a.centre[0]:.4g}, {a.centre[1]:.4g}) µm"


def _inside(points_x, points_y, a: Adhesion, tol: float) -> np.ndarray:
    return (np.abs(points_x - a.centre[0]) <= 0.5 * a.size + tol) & (np.abs(points_y - a.centre[1])
                                                                      <= 0.5 * a.size + tol)


def full_node_counts(adhesions: list[Adhesion], lines, mirrors, tol: float) -> list[int]:
    """Each adhesion's node count on the full block's top (its force's share per node)."""
    x, y = (np.concatenate([-line[:0:-1], line]) if mirrored else line for line, mirrored in zip(lines[:2], mirrors))
    X, Y = np.meshgrid(x, y, indexing="ij")
    counts = [int(_inside(X, Y, a, tol).sum()) for a in adhesions]
    for k, (a, n) in enumerate(zip(adhesions, counts)):
        if n == 0:
            raise SceneError(f"adhesion {k} of cell {a.cell} at {_at(a)} holds no mesh node: give "
                             f"geometry.fine_size below its side, cell.adhesion_size = {a.size:g} µm")
    return counts


def cell_traction(gel, adhesions: list[Adhesion]):
    """(dirichlet, point_loads, per-adhesion node counts) of the cell on ``gel`` (a
    CellGelMesh) for HyperelasticProblem; the loads are nN at load factor 1."""
    domain, tags, g = gel.mesh, gel.facet_tags, gel.geometry
    fdim = domain.topology.dim - 1
    tol = 1e-6 * max(g.lateral_size, g.thickness)
    counts = full_node_counts(adhesions, gel.lines, gel.mirrors, tol)

    def dirichlet(V):
        def fix(face, components):
            facets = tags.find(CELL_GEL_TAGS[face])
            return [fem.dirichletbc(0.0, fem.locate_dofs_topological(V.sub(c), fdim, facets), V.sub(c))
                    for c in components]

        bcs = fix("bottom", (0, 1, 2))
        for axis, (low, high) in enumerate((("x_min", "x_max"), ("y_min", "y_max"))):
            if gel.mirrors[axis]:
                bcs += fix(low, (axis,))  # the symmetry plane: no normal displacement
            elif g.lateral == "fixed":
                bcs += fix(low, (0, 1, 2))
            if g.lateral == "fixed":
                bcs += fix(high, (0, 1, 2))
        return bcs, lambda load_factor: None

    def point_loads(V):
        bs = V.dofmap.index_map_bs
        loads = []
        for a, n, (nodes, weight) in zip(adhesions, counts, adhesion_nodes(V, gel, adhesions)):
            for component in (0, 1):
                if a.force[component] != 0.0:
                    loads.append((nodes * bs + component, weight * a.force[component] / n))
        return loads

    return dirichlet, point_loads, counts


def adhesion_nodes(V, gel, adhesions: list[Adhesion]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per adhesion: this rank's owned top nodes (blocks of V) inside its patch, and their
    weights, ½ on each symmetry plane of a reduced model (module docstring)."""
    g = gel.geometry
    tol = 1e-6 * max(g.lateral_size, g.thickness)
    owned = V.dofmap.index_map.size_local
    X = V.tabulate_dof_coordinates()[:owned]
    top = np.isclose(X[:, 2], g.thickness, atol=tol)
    weight = np.ones(owned)
    for axis, mirrored in enumerate(gel.mirrors):
        if mirrored:
            weight[np.isclose(X[:, axis], 0.0, atol=tol)] *= 0.5
    out = []
    for a in adhesions:
        nodes = np.nonzero(top & _inside(X[:, 0], X[:, 1], a, tol))[0]
        out.append((nodes.astype(np.int32), weight[nodes]))
    return out


def set_point_on_cell(name: str, problem, gel, adhesions: list[Adhesion]):
    """The set point ``name`` of the whole cell(s) on ``gel``, on its reduced model too:
    the mean ``|u|`` over every adhesion's nodes, or the work of every adhesion's force."""
    from fenicsfiber.problem.set_points import CellWork, FADisplacement

    if name == "work":
        return CellWork.of(problem, copies=2 ** sum(gel.mirrors))
    if name != "fa_displacement":
        raise SceneError(f"loading.set_point of a cell scene must be 'fa_displacement' or 'work', got {name!r}")
    # a node in two patches (they never overlap: check_layout) would count once per patch
    parts = adhesion_nodes(problem.V, gel, adhesions)
    blocks = np.concatenate([nodes for nodes, _ in parts])
    weights = np.concatenate([weight for _, weight in parts])
    return FADisplacement(problem.domain.comm, blocks, problem.V.dofmap.index_map_bs, weights)


def kept(adhesions: list[Adhesion], mirrors, tol: float) -> list[Adhesion]:
    """The adhesions whose patch meets the model's part of the block (x ≥ 0, y ≥ 0 where
    mirrored); the others are their mirror images' to carry."""
    return [a for a in adhesions
            if all(not m or a.centre[d] + 0.5 * a.size >= -tol for d, m in enumerate(mirrors))]


def net_reaction(problem) -> np.ndarray:
    """Σ of the reactions at the supports (nN, per component): the internal nodal forces
    at the Dirichlet dofs, which balance the loads (zero for a contractile cell on the
    whole block; a reduced model's symmetry planes carry reactions of their own)."""
    force = problem.internal_force()
    dofs = problem.dirichlet_dofs()
    local = np.array([force.array[dofs[dofs % 3 == c]].sum() for c in range(3)])
    force.destroy()
    return problem.domain.comm.allreduce(local, op=MPI.SUM)
