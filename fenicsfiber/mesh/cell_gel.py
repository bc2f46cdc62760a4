"""A 3D gel block under a whole cell, built with Gmsh (units: µm).

The block is x, y ∈ [−L/2, L/2] (the cell layout's centre at x = y = 0, L the
``lateral_size``) and z ∈ [0, h], top z = h, bottom fixed.  Where the layout is symmetric
under x → −x or y → −y the model keeps only x ≥ 0 or y ≥ 0 (``mirrors``), with those
planes as symmetry planes; the node lines are those of the full block, so a reduced
model and the full one share every node they both have.

The mesh is the tensor layout of the paper's gel in 3D: uniform ``fine_size`` spacing
over the region the focal adhesions cover (``extent``, a margin of two fine elements
around it) and down to ``refined_depth``, graded geometrically (``growth_rate``) to
``coarse_size`` outward and downward; hexahedra by Gmsh's layered extrusion, whose node
positions are exactly these.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fenicsfiber.errors import SceneError
from fenicsfiber.mesh.gel import _graded, _uniform, _with_gmsh, add_face_groups, available_memory
from fenicsfiber.mesh.local_refinement import extrusion_layers
from fenicsfiber.validation import require_choice, require_non_negative, require_positive

#: Facet tags of the block's faces.
CELL_GEL_TAGS = {"x_min": 1, "x_max": 2, "y_min": 3, "y_max": 4, "bottom": 5, "top": 6}
LATERAL = ("fixed", "free")
SYMMETRY = ("auto", "none")


@dataclasses.dataclass(frozen=True)
class CellGelGeometry:
    """The gel block under a cell (µm).  ``lateral_size`` 0 means 8 × the cell layout's
    largest distance from its centre (at least 6 cell radii, as the field's studies use)."""

    thickness: float = 50.0
    lateral_size: float = 0.0
    fine_size: float = 1.0  # µm over the cell's footprint
    coarse_size: float = 10.0  # µm far from it
    growth_rate: float = 1.3
    refined_depth: float = 2.0  # µm of fine elements below the top
    lateral: str = "fixed"  # the four side faces: fixed, or free (traction-free)
    symmetry: str = "auto"  # use the layout's symmetry planes ("auto") or model the whole block ("none")

    def __post_init__(self):
        require_positive("geometry.thickness", self.thickness)
        require_non_negative("geometry.lateral_size", self.lateral_size)
        require_positive("geometry.fine_size", self.fine_size)
        require_positive("geometry.coarse_size", self.coarse_size)
        require_positive("geometry.refined_depth", self.refined_depth)
        if self.coarse_size < self.fine_size:
            raise SceneError(f"geometry.coarse_size = {self.coarse_size} must be >= geometry.fine_size = "
                             f"{self.fine_size}")
        if not 1.0 < self.growth_rate <= 2.0:
            raise SceneError(f"geometry.growth_rate must lie in (1, 2], got {self.growth_rate!r}")
        require_choice("geometry.lateral", self.lateral, set(LATERAL))
        require_choice("geometry.symmetry", self.symmetry, set(SYMMETRY))


def half_line(extent: float, half_size: float, g: CellGelGeometry) -> np.ndarray:
    """Node positions from 0 to ``half_size``: uniform to ``extent`` + 2 fine elements,
    then graded."""
    fine_end = min(extent + 2.0 * g.fine_size, half_size)
    fine = _uniform(0.0, fine_end, g.fine_size)
    if fine_end >= half_size - 1e-9:
        return fine
    return np.concatenate([fine[:-1], _graded(fine_end, half_size, g.fine_size, g.coarse_size, g.growth_rate)])


def node_lines(g: CellGelGeometry, extent: tuple[float, float], mirrors: tuple[bool, bool]):
    """The x, y and z node lines of the model: (x, y) of the full block, or its x ≥ 0 /
    y ≥ 0 half where ``mirrors`` says so, and z from the bottom (0) to the top (h)."""
    lines = []
    for reach, mirrored in zip(extent, mirrors):
        half = half_line(reach, 0.5 * g.lateral_size, g)
        lines.append(half if mirrored else np.concatenate([-half[:0:-1], half]))
    depth = min(g.refined_depth, g.thickness)
    top = _uniform(g.thickness - depth, g.thickness, g.fine_size)
    below = g.thickness - depth - _graded(0.0, g.thickness - depth, g.fine_size, g.coarse_size, g.growth_rate)
    z = np.concatenate([below[::-1][:-1], top]) if g.thickness > depth + 1e-9 else top
    return lines[0], lines[1], z


#: Peak memory a cell scene's run takes per element of its block (bytes), measured on the
#: 2-core machines at 38 663 elements on 2 ranks (docs/studies/cell.md): the continuum
#: 134 kB, MUMPS's factor of the 3D block most of it (the paper's one-element-wide gel
#: takes 55 kB); Delaunay 448 kB.  MUMPS's share grows with the block, so these are floors
#: for larger ones.
BYTES_PER_CELL = {"continuum": 1.4e5, "fibers": 4.5e5}


def check_cell_gel_size(g: CellGelGeometry, extent, mirrors, bytes_per_cell: float,
                        available: float | None = None) -> int:
    """The model's cell count; SceneError, naming the estimate and the fields that set
    it, where the run would need more memory than the machine has (at ``bytes_per_cell``,
    ``BYTES_PER_CELL`` for a run)."""
    x, y, z = node_lines(g, extent, mirrors)
    cells = (len(x) - 1) * (len(y) - 1) * (len(z) - 1)
    need = cells * bytes_per_cell
    available = available_memory() if available is None else available
    if need > available:
        raise SceneError(
            f"geometry: the cell's gel mesh would have {cells} cells ({len(x)} × {len(y)} × {len(z)} nodes), which "
            f"need about {need / 1e9:.3g} GB of memory; {available / 1e9:.3g} GB are available. Its size comes from "
            f"geometry.fine_size = {g.fine_size:g} µm over the adhesions' footprint, geometry.coarse_size = "
            f"{g.coarse_size:g} µm, geometry.growth_rate = {g.growth_rate:g}, geometry.lateral_size = "
            f"{g.lateral_size:g} µm and geometry.thickness = {g.thickness:g} µm: give larger element sizes or a "
            "smaller block")
    return cells


@dataclasses.dataclass
class CellGelMesh:
    """A distributed cell-gel mesh, its facet tags, geometry and node lines (µm)."""

    mesh: object
    facet_tags: object
    geometry: CellGelGeometry
    lines: tuple  # (x, y, z) node lines of this model
    mirrors: tuple[bool, bool]  # x = 0 and y = 0 are symmetry planes


def build_cell_gel(g: CellGelGeometry, extent: tuple[float, float], mirrors: tuple[bool, bool],
                   comm=None) -> CellGelMesh:
    """The block under a cell whose adhesions reach ``extent`` (µm, in x and y) from its
    centre, reduced by the symmetry planes ``mirrors`` (Gmsh on rank 0, distributed)."""
    import dolfinx.io.gmsh
    from mpi4py import MPI

    comm = MPI.COMM_WORLD if comm is None else comm
    x, y, z = node_lines(g, extent, mirrors)

    def build(gmsh):
        if comm.rank == 0:
            geo = gmsh.model.geo
            origin = geo.addPoint(x[0], y[0], z[0])
            line = [e for e in geo.extrude([(0, origin)], x[-1] - x[0], 0, 0, *extrusion_layers(x), recombine=True)
                    if e[0] == 1]
            surface = [e for e in geo.extrude(line, 0, y[-1] - y[0], 0, *extrusion_layers(y), recombine=True)
                       if e[0] == 2]
            volume = [e for e in geo.extrude(surface, 0, 0, z[-1] - z[0], *extrusion_layers(z), recombine=True)
                      if e[0] == 3]
            geo.synchronize()
            gmsh.model.addPhysicalGroup(3, [tag for _, tag in volume], 1, name="gel")
            planes = {"x_min": (0, x[0]), "x_max": (0, x[-1]), "y_min": (1, y[0]), "y_max": (1, y[-1]),
                      "bottom": (2, z[0]), "top": (2, z[-1])}
            add_face_groups(gmsh, planes, CELL_GEL_TAGS, 1e-6 * max(g.lateral_size, g.thickness))
            gmsh.model.mesh.generate(3)
        return dolfinx.io.gmsh.model_to_mesh(gmsh.model, comm, 0, gdim=3)

    data = _with_gmsh(build)
    return CellGelMesh(data.mesh, data.facet_tags, g, (x, y, z), tuple(mirrors))
