"""Hexahedral gel block built with Gmsh (units: µm).

The block is x ∈ [0, length] (cell centre at x = 0), y ∈ [0, thickness] (top y =
thickness), z ∈ [0, width], with exactly one element through the width: an x–y
section meshed in quadrilaterals and extruded by one layer.  Two layouts of the section:

- ``"tensor"``: node lines are a tensor product: uniform ``fine_size`` spacing inside
  the refined region (x ≤ refined_length, y ≥ thickness − refined_depth) and geometric
  grading (ratio ``growth_rate``) out to ``coarse_size``, so the refined columns and
  rows run through the whole block.  The hexahedra come from Gmsh layered extrusion with
  recombination — the structured mesh with node positions we choose exactly, which
  Gmsh's transfinite progression cannot express for a uniform-then-graded line.
- ``"local"``: the refined region alone is structured (the same x node lines),
  the rest unstructured quadrilaterals graded in size away from it (local_refinement.py).

Either way the focal-adhesion band edges (fa_start, fa_end) are node lines, so the FA
holds (n + 1) × 2 nodes.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from fenicsfiber.errors import SceneError
from fenicsfiber.mesh.local_refinement import add_section, extrusion_layers
from fenicsfiber.validation import require_choice, require_positive

LAYOUTS = ("tensor", "local")

#: Facet tag values of the gel block's six faces.
FACET_TAGS = {"left": 1, "right": 2, "bottom": 3, "top": 4, "front": 5, "back": 6}


@dataclasses.dataclass(frozen=True)
class GelGeometry:
    """Gel block and refinement, all in µm (paper defaults, docs/model.md §1), and the layout
    of the mesh's section ("tensor" or "local", module docstring)."""

    length: float = 75.0
    width: float = 4.0
    thickness: float = 10.0
    fa_start: float = 9.0
    fa_end: float = 15.0
    refined_length: float = 24.0
    refined_depth: float = 5.0
    fine_size: float = 0.6
    coarse_size: float = 4.0
    growth_rate: float = 1.2
    # "tensor": node lines through the whole block (every run before the local layout);
    # "local": structured only in the refined region, unstructured quads graded outside
    # (local_refinement.py: 3776 against 1715 cells at h = 200 µm)
    layout: str = "tensor"

    def __post_init__(self):
        for field in dataclasses.fields(self):
            if field.name != "layout":
                require_positive(f"geometry.{field.name}", getattr(self, field.name))
        require_choice("geometry.layout", self.layout, LAYOUTS)
        if not 0.0 <= self.fa_start < self.fa_end <= self.refined_length <= self.length:
            raise SceneError(
                "geometry: need 0 <= fa_start < fa_end <= refined_length <= length, got "
                f"fa_start={self.fa_start}, fa_end={self.fa_end}, "
                f"refined_length={self.refined_length}, length={self.length}"
            )
        if self.coarse_size < self.fine_size:
            raise SceneError(
                f"geometry.coarse_size must be >= fine_size ({self.fine_size}), got {self.coarse_size}"
            )
        if not 1.0 <= self.growth_rate <= 2.0:
            raise SceneError(f"geometry.growth_rate must lie in [1, 2], got {self.growth_rate}")

    @property
    def fa_area(self) -> float:
        """Undeformed focal-adhesion area (µm²)."""
        return (self.fa_end - self.fa_start) * self.width

    @property
    def fa_mean_radius(self) -> float:
        """Mean distance of the FA band from the cell centre x = 0 (µm)."""
        return 0.5 * (self.fa_start + self.fa_end)

    def scaled(self, factor: float) -> "GelGeometry":
        """The same block with fine and coarse element sizes multiplied by ``factor``."""
        return dataclasses.replace(
            self, fine_size=self.fine_size * factor, coarse_size=self.coarse_size * factor
        )


def _uniform(start: float, stop: float, size: float) -> np.ndarray:
    n = max(1, int(np.ceil((stop - start) / size - 1e-9)))
    return np.linspace(start, stop, n + 1)


def _graded(start: float, stop: float, fine: float, coarse: float, rate: float) -> np.ndarray:
    """Nodes from ``start`` (size ≈ fine·rate) growing geometrically to ``coarse`` at ``stop``."""
    span = stop - start
    if span <= 0.0:
        return np.array([start])
    sizes, size, total = [], fine, 0.0
    while total < span - 1e-12:  # the running total: linear in the layer count
        size = min(size * rate, coarse)
        sizes.append(size)
        total += size
    sizes = np.asarray(sizes) * (span / total)
    return start + np.concatenate([[0.0], np.cumsum(sizes)])


def _uniform_count(span: float, size: float) -> int:
    return max(1, int(np.ceil(span / size - 1e-9)))


def _graded_count(span: float, fine: float, coarse: float, rate: float) -> int:
    """How many intervals ``_graded`` makes over ``span`` (without making them)."""
    if span <= 0.0:
        return 0
    count, size, total = 0, fine, 0.0
    while total < span - 1e-12 and size < coarse and rate > 1.0:  # the growing part: log(coarse/fine) steps
        size = min(size * rate, coarse)
        count, total = count + 1, total + size
    if total < span - 1e-12:
        count += int(np.ceil((span - total) / size - 1e-12))
    return count


def estimated_size(geometry: "GelGeometry") -> tuple[int, int]:
    """(cells, nodes) of the gel's mesh, counted from its node lines without making
    them (exact for the "tensor" layout, an upper bound for "local")."""
    g = geometry
    nx = (_uniform_count(g.fa_start, g.fine_size) if g.fa_start > 0 else 0) \
        + _uniform_count(g.fa_end - g.fa_start, g.fine_size) \
        + (_uniform_count(g.refined_length - g.fa_end, g.fine_size) if g.refined_length > g.fa_end else 0) \
        + _graded_count(g.length - g.refined_length, g.fine_size, g.coarse_size, g.growth_rate)
    depth = min(g.refined_depth, g.thickness)
    ny = _uniform_count(depth, g.fine_size) + _graded_count(g.thickness - depth, g.fine_size, g.coarse_size,
                                                            g.growth_rate)
    return nx * ny, 2 * (nx + 1) * (ny + 1)


#: Memory a run takes per cell of the gel (bytes), measured on the 2-core machines: the
#: continuum 55 kB (MUMPS's factor of the one-element-wide mesh included), a fiber model
#: about 0.3 MB (8 Gauss points' networks; network.count = 6 .. 50 changes little)
BYTES_PER_CELL = {"continuum": 55e3, "fibers": 3e5}
#: A run of more cells than this says its mesh size before meshing.
LARGE_MESH_CELLS = 20_000


def available_memory() -> float:
    """Bytes of memory available on this machine (MemAvailable), or its physical memory."""
    try:
        for line in open("/proc/meminfo"):
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024
    except OSError:
        pass
    return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def check_mesh_size(geometry: "GelGeometry", bytes_per_cell: float, available: float | None = None) -> tuple[int, int]:
    """(cells, nodes) of the gel's mesh; SceneError, naming the estimate and the fields
    that set it, where the run would need more memory than the machine has."""
    cells, nodes = estimated_size(geometry)
    need = cells * bytes_per_cell
    available = available_memory() if available is None else available
    if need > available:
        g = geometry
        raise SceneError(
            f"geometry: the gel mesh would have about {cells:.3g} cells ({nodes:.3g} nodes), which need about "
            f"{need / 1e9:.3g} GB of memory; {available / 1e9:.3g} GB are available. Its size comes from "
            f"geometry.fine_size = {g.fine_size:g} µm (over the refined {g.refined_length:g} × "
            f"{min(g.refined_depth, g.thickness):g} µm), geometry.coarse_size = {g.coarse_size:g} µm and "
            f"geometry.growth_rate = {g.growth_rate:g} (over geometry.length = {g.length:g} and "
            f"geometry.thickness = {g.thickness:g} µm): give larger element sizes or a smaller gel")
    return cells, nodes


def gel_node_coordinates(geometry: GelGeometry) -> tuple[np.ndarray, np.ndarray]:
    """The x and y node lines of the structured gel mesh (µm)."""
    g = geometry
    x = np.concatenate(
        [
            _uniform(0.0, g.fa_start, g.fine_size)[:-1] if g.fa_start > 0 else np.empty(0),
            _uniform(g.fa_start, g.fa_end, g.fine_size)[:-1],
            _uniform(g.fa_end, g.refined_length, g.fine_size)[:-1] if g.refined_length > g.fa_end else np.empty(0),
            _graded(g.refined_length, g.length, g.fine_size, g.coarse_size, g.growth_rate),
        ]
    )
    depth = min(g.refined_depth, g.thickness)
    y_fine = _uniform(g.thickness - depth, g.thickness, g.fine_size)
    y_coarse = g.thickness - depth - _graded(0.0, g.thickness - depth, g.fine_size, g.coarse_size, g.growth_rate)
    y = np.concatenate([y_coarse[::-1][:-1], y_fine])
    return x, y


def _add_gel_model(gmsh, geometry: GelGeometry) -> None:
    """Build the gel in the current Gmsh model (hexahedra only), with physical groups."""
    x, y = gel_node_coordinates(geometry)
    geo = gmsh.model.geo
    if geometry.layout == "local":
        refined_y = geometry.thickness - min(geometry.refined_depth, geometry.thickness)
        surfaces = add_section(gmsh, geometry, x[x <= geometry.refined_length + 1e-9], y[y >= refined_y - 1e-9])
    else:
        origin = geo.addPoint(0.0, 0.0, 0.0)
        line = [e for e in geo.extrude([(0, origin)], geometry.length, 0, 0, *extrusion_layers(x), recombine=True)
                if e[0] == 1]
        surfaces = [e[1] for e in geo.extrude(line, 0, geometry.thickness, 0, *extrusion_layers(y), recombine=True)
                    if e[0] == 2]
    vol = [e for e in geo.extrude([(2, s) for s in surfaces], 0, 0, geometry.width, [1], recombine=True)
           if e[0] == 3]
    geo.synchronize()
    gmsh.model.addPhysicalGroup(3, [tag for _, tag in vol], 1, name="gel")

    planes = {
        "left": (0, 0.0), "right": (0, geometry.length),
        "bottom": (1, 0.0), "top": (1, geometry.thickness),
        "front": (2, 0.0), "back": (2, geometry.width),
    }
    add_face_groups(gmsh, planes, FACET_TAGS, 1e-6 * max(geometry.length, geometry.thickness))
    gmsh.model.mesh.generate(3)
    types = [gmsh.model.mesh.getElementProperties(t)[0] for t in gmsh.model.mesh.getElementTypes(3)]
    if types != ["Hexahedron 8"]:  # DOLFINx meshes hold one cell type
        raise RuntimeError(f"gel mesh ({geometry.layout} layout) has cells {types}, not only hexahedra")


def add_face_groups(gmsh, planes: dict, tags: dict, tol: float) -> None:
    """A physical group of the surfaces lying in each plane ``name -> (axis, value)`` of
    an axis-aligned block, tagged ``tags[name]``."""
    for name, (axis, value) in planes.items():
        inside = []
        for _, tag in gmsh.model.getEntities(2):
            box = gmsh.model.getBoundingBox(2, tag)
            if abs(box[axis] - value) < tol and abs(box[axis + 3] - value) < tol:
                inside.append(tag)
        gmsh.model.addPhysicalGroup(2, inside, tags[name], name=name)


def _restore_signal_handlers() -> None:
    """Gmsh resets SIGINT's and SIGTERM's handlers to the system's default when it starts
    and stops; the handlers Python believes in (the CLI's: the run ends as interrupted or
    terminated, its checkpoint kept) are installed again."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            handler = signal.getsignal(signum)
            if handler is not None:
                signal.signal(signum, handler)


def _with_gmsh(action):
    import gmsh

    started_here = not gmsh.isInitialized()
    if started_here:
        gmsh.initialize(interruptible=False)
        _restore_signal_handlers()
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add("gel")
    try:
        return action(gmsh)
    finally:
        gmsh.model.remove()
        if started_here:
            gmsh.finalize()
            _restore_signal_handlers()


@dataclasses.dataclass
class GelMesh:
    """A distributed gel mesh with its facet tags and geometry (µm)."""

    mesh: object
    facet_tags: object
    geometry: GelGeometry

    def top_marker(self, tol: float | None = None):
        """Marker of points (X: (3, n)) on the top surface."""
        g = self.geometry
        tol = 1e-6 * g.length if tol is None else tol

        def marker(X):
            return np.isclose(X[1], g.thickness, atol=tol)

        return marker

    def top_fa_marker(self, tol: float | None = None):
        """Marker of points (X: (3, n)) on the top surface inside the FA band."""
        g = self.geometry
        tol = 1e-6 * g.length if tol is None else tol
        top = self.top_marker(tol)

        def marker(X):
            return top(X) & (X[0] >= g.fa_start - tol) & (X[0] <= g.fa_end + tol)

        return marker


def build_gel_mesh(geometry: GelGeometry, comm=None) -> GelMesh:
    """Build the gel with Gmsh on rank 0 of ``comm`` and distribute it with dolfinx.io.gmsh."""
    from mpi4py import MPI
    import dolfinx.io.gmsh

    comm = MPI.COMM_WORLD if comm is None else comm

    def build(gmsh):
        if comm.rank == 0:
            _add_gel_model(gmsh, geometry)
        return dolfinx.io.gmsh.model_to_mesh(gmsh.model, comm, 0, gdim=3)

    data = _with_gmsh(build)
    return GelMesh(mesh=data.mesh, facet_tags=data.facet_tags, geometry=geometry)


def write_gel_msh(geometry: GelGeometry, path: str | Path) -> Path:
    """Write the gel mesh as a Gmsh .msh file (for inspection or other solvers)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(gmsh):
        _add_gel_model(gmsh, geometry)
        gmsh.write(str(path))
        return path

    return _with_gmsh(write)
