"""A whole cell on a 3D gel (``loading.type = "cell"``, the ``[cell]`` section; µm, nN).

The cell is a disc or ellipse on the gel's top surface with its focal adhesions on its
rim (or at the positions of a CSV file), each pulling towards the cell's centre; an
optional second, identical cell sits at a given centre-to-centre distance along x.
The run builds only the block, the model and what ``[output]`` asks for, and writes
``metrics.json``, ``radial_profile.csv`` (and the profile 10 µm down), the vertical
section's maps, ``fields.xdmf`` and pictures to ``<output.directory>/<name>_h<h>/``
(``io.cell_results``; docs/model.md §8).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fenicsfiber.errors import ConvergenceError, SceneError
from fenicsfiber.validation import require_int, require_non_negative, require_number, require_positive


@dataclasses.dataclass(frozen=True)
class CellLayout:
    """The cell(s) on the gel: radii (µm; radius_y 0 for a disc), the adhesions on the rim
    (count, side in µm, force each in nN towards the centre) or read from
    ``adhesions_file`` (CSV ``x_um, y_um[, force_nN]`` relative to the centre; the scene
    records the sha256 of its bytes, ``adhesions_digest``, and a run refuses a file that
    has changed since), a second
    cell ``second_cell_distance`` µm away along x (0: none), and the direction (degrees
    from x) of the radial profile."""

    radius: float = 10.0
    radius_y: float = 0.0
    adhesions: int = 8
    adhesion_size: float = 2.0
    adhesion_force: float = 6.0
    adhesions_file: str = ""
    # recorded by the scene from the file (not a scene key): the fingerprint holds it
    adhesions_digest: str = dataclasses.field(default="", metadata={"recorded": True})
    second_cell_distance: float = 0.0
    profile_angle: float = 0.0
    sensing_threshold: float = 0.1  # µm: the depth of sensing is that of |u| ≥ this

    def __post_init__(self):
        require_positive("cell.radius", self.radius)
        require_non_negative("cell.radius_y", self.radius_y)
        require_int("cell.adhesions", self.adhesions)
        require_positive("cell.adhesion_size", self.adhesion_size)
        require_positive("cell.adhesion_force", self.adhesion_force)
        require_non_negative("cell.second_cell_distance", self.second_cell_distance)
        require_number("cell.profile_angle", self.profile_angle)
        require_positive("cell.sensing_threshold", self.sensing_threshold)
        if self.second_cell_distance and self.second_cell_distance < 2 * max(self.radii) + self.adhesion_size:
            raise SceneError(f"cell.second_cell_distance = {self.second_cell_distance:g} µm: the second cell would "
                             f"overlap the first (their rims with the adhesions need at least "
                             f"{2 * max(self.radii) + self.adhesion_size:g} µm between the centres)")

    @property
    def radii(self) -> tuple[float, float]:
        return self.radius, self.radius_y or self.radius

    def centres(self) -> list[tuple[float, float]]:
        """The cells' centres: the origin, or ±d/2 on x for two (the one at +d/2 first)."""
        d = self.second_cell_distance
        return [(0.5 * d, 0.0), (-0.5 * d, 0.0)] if d else [(0.0, 0.0)]

    def build(self):
        """Every adhesion of every cell (``problem.cell_loads.Adhesion``)."""
        from fenicsfiber.problem.cell_loads import at_offsets, ring

        adhesions = []
        for k, centre in enumerate(self.centres()):
            if self.adhesions_file:
                offsets, forces = read_adhesions(Path(self.adhesions_file), self.adhesion_force,
                                                 self.adhesions_digest)
                adhesions += at_offsets(centre, offsets, forces, self.adhesion_size, k)
            else:
                adhesions += ring(centre, self.radii, self.adhesions, self.adhesion_force, self.adhesion_size, k)
        return adhesions

    @property
    def extent(self) -> tuple[float, float]:
        """How far the adhesions reach from the block's centre, in x and in y (µm)."""
        return reach_of(self.build())


def reach_of(adhesions) -> tuple[float, float]:
    """How far ``adhesions`` (their patches included) reach from the block's centre, in x
    and in y (µm): a caller that has built the layout once takes it from there."""
    return tuple(float(max(abs(a.centre[d]) + 0.5 * a.size for a in adhesions)) for d in (0, 1))


def adhesions_digest(path: Path) -> str:
    """The sha256 of an adhesions file's bytes: what the scene's fingerprint holds of it."""
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as err:
        raise SceneError(f"cell.adhesions_file {path} cannot be read ({err.strerror or err})") from None


def read_adhesions(path: Path, default_force: float, digest: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Positions (µm, relative to the cell's centre) and forces (nN) of a CSV file with
    columns x_um, y_um and optionally force_nN; with ``digest``, only the file it is of."""
    if digest and adhesions_digest(path) != digest:
        raise SceneError(f"cell.adhesions_file {path} has changed since the scene was read: "
                         "read the scene again so that its fingerprint is of the file as it is now")
    try:
        rows = list(csv.DictReader(io.StringIO(path.read_text())))
    except (OSError, UnicodeDecodeError) as err:
        raise SceneError(f"cell.adhesions_file {path} cannot be read ({getattr(err, 'strerror', None) or err})") \
            from None
    if not rows or not {"x_um", "y_um"} <= set(rows[0]):
        raise SceneError(f"cell.adhesions_file {path} needs a header with x_um, y_um (and optionally force_nN) "
                         "and at least one row")
    try:
        offsets = np.array([[float(r["x_um"]), float(r["y_um"])] for r in rows])
        forces = np.array([float(r.get("force_nN") or default_force) for r in rows])
    except ValueError as err:
        raise SceneError(f"cell.adhesions_file {path}: {err}") from None
    if not np.all(np.isfinite(offsets)) or not np.all(forces > 0):
        raise SceneError(f"cell.adhesions_file {path}: positions must be finite and forces > 0")
    return offsets, forces


def resolved_geometry(geometry, layout: CellLayout):
    """The block with its default lateral size (8 × the layout's reach, at least 6 cell
    radii on each side) filled in, and every adhesion checked against it and its mesh:
    inside the top, apart from the others, holding a node."""
    from fenicsfiber.mesh.cell_gel import node_lines
    from fenicsfiber.problem.cell_loads import check_layout, full_node_counts, kept

    adhesions = layout.build()
    extent = reach_of(adhesions)
    if geometry.lateral_size == 0.0:
        reach = max(extent)
        side = 2 * max(4.0 * reach, reach + 6 * max(layout.radii))
        geometry = dataclasses.replace(geometry, lateral_size=float(side))
    check_layout(adhesions, geometry.lateral_size)
    mirrors = layout_mirrors(geometry, adhesions)
    tol = 1e-6 * max(geometry.lateral_size, geometry.thickness)
    full_node_counts(kept(adhesions, mirrors, tol), node_lines(geometry, extent, mirrors), mirrors, tol)
    return geometry


def layout_mirrors(geometry, adhesions) -> tuple[bool, bool]:
    """The symmetry planes the model uses: those of the layout's ``adhesions``, unless the
    scene says none."""
    from fenicsfiber.problem.cell_loads import symmetry_planes

    if geometry.symmetry == "none":
        return False, False
    return symmetry_planes(adhesions, 1e-9 * max(geometry.lateral_size, 1.0))


def model_mirrors(scene) -> tuple[bool, bool]:
    return layout_mirrors(scene.geometry, scene.cell.build())


def run_cell(scene, comm=MPI.COMM_WORLD, progress: bool = True) -> dict:
    """The cell on its gel: build, solve the load path, measure, write (collective)."""
    from fenicsfiber.analysis.cell import cell_metrics
    from fenicsfiber.io.run_folder import RunFolder, folder_name
    from fenicsfiber.io.cell_results import write_cell_results
    from fenicsfiber.io.tables import write_json
    from fenicsfiber.mesh.cell_gel import BYTES_PER_CELL, build_cell_gel, check_cell_gel_size
    from fenicsfiber.mesh.gel import LARGE_MESH_CELLS
    from fenicsfiber.parallel import on_rank0
    from fenicsfiber.problem.cell_loads import cell_traction, kept
    from fenicsfiber.problem.hyperelastic import HyperelasticProblem
    from fenicsfiber.problem.load_stepping import solve_load_path
    from fenicsfiber.provenance import run_record
    from fenicsfiber.scenes.runner import say, build_material
    from fenicsfiber.scenes.traction_stages import Progress

    g, layout, loading = scene.geometry, scene.cell, scene.loading
    start = time.perf_counter()
    # the layout built once: an adhesions file is read (and its digest checked) here alone
    every = layout.build()
    mirrors, extent = layout_mirrors(g, every), reach_of(every)
    per_cell = BYTES_PER_CELL["fibers" if scene.fibers is not None else "continuum"]
    cells = check_cell_gel_size(g, extent, mirrors, per_cell)  # before anything is made
    if cells > LARGE_MESH_CELLS:
        say(comm, f"{folder_name(scene.name, g.thickness)}: a large gel mesh, {cells} cells "
                   f"(about {cells * per_cell / 1e9:.2g} GB)")
    tol = 1e-6 * max(g.lateral_size, g.thickness)
    adhesions = kept(every, mirrors, tol)
    # with a set point the load factor is the unknown force (nN) of an adhesion that pulls
    # cell.adhesion_force as given: the layout's forces become its proportions
    unit = layout.adhesion_force if loading.set_point else 1.0
    loaded = [dataclasses.replace(a, force=tuple(f / unit for f in a.force)) for a in adhesions]
    with RunFolder(scene.output_dir / folder_name(scene.name, g.thickness), comm) as out:
        gel = build_cell_gel(g, extent, mirrors, comm)
        dirichlet, point_loads, counts = cell_traction(gel, loaded)
        problem = HyperelasticProblem(gel.mesh, build_material(scene, gel.mesh), dirichlet, point_loads, scene.solver)
        control = problem
        if loading.set_point:
            from fenicsfiber.problem.cell_loads import set_point_on_cell
            from fenicsfiber.problem.set_point import SetPointProblem

            set_point = set_point_on_cell(loading.set_point, problem, gel, loaded)
            control = SetPointProblem(problem, set_point, loading.target)
        bar = Progress(comm, scene.loading.steps, f"cell h={g.thickness:g} µm", progress)
        fields = sampler = None
        if scene.outputs.xdmf:
            from fenicsfiber.analysis.stress import StressSampler
            from fenicsfiber.io.xdmf import FieldWriter

            sampler = StressSampler(problem) if scene.outputs.stress else None
            fields = FieldWriter(out / "fields.xdmf", problem, with_stress=sampler is not None)

        def on_step(result):
            bar.step(result)
            if fields is not None:
                fields.write(result.load_factor, None if sampler is None else sampler.cell_average(sampler.gauss()))

        try:
            history = solve_load_path(control, loading.steps, loading.max_cutbacks, on_step)
        except ConvergenceError as err:
            on_rank0(comm, write_json, out / "status.json", {"converged": False, "message": str(err),
                                                             "scene_fingerprint": scene.fingerprint})
            raise
        finally:
            bar.close()
            if fields is not None:
                fields.close()
        metrics, profiles = cell_metrics(gel, problem.u, layout, adhesions, layout.sensing_threshold)
        # the force (nN) of an adhesion that pulls cell.adhesion_force as given
        scale = problem.load_factor * layout.adhesion_force / unit
        metrics.update({"adhesion_force_nN": scale, "cell_force_nN": scale / layout.adhesion_force * float(
            sum(np.hypot(*a.force) for a in every if a.cell == 0))})
        if control is not problem:
            metrics.update({"set_point": loading.set_point, "set_point_target": loading.target,
                            "set_point_value": set_point.value(problem.u.x.petsc_vec, problem.load_factor)})
        metrics.update({"scene": scene.name, "model": scene.model, "scene_fingerprint": scene.fingerprint,
                        "converged": True, "thickness_um": g.thickness, "lateral_size_um": g.lateral_size,
                        "symmetry_planes": [axis for axis, m in zip("xy", mirrors) if m],
                        "cells": gel.mesh.topology.index_map(3).size_global, "ranks": comm.size,
                        "load_steps": len(history), "newton_iterations": int(sum(r.iterations for r in history)),
                        "adhesion_nodes": counts, "wall_time_s": time.perf_counter() - start})
        if problem.supplied_at_points:
            metrics.update(problem.material.solver_summary())
        section = None
        if scene.outputs.pictures or layout.second_cell_distance:
            from fenicsfiber.analysis.cell_section import cell_section, midway

            section = cell_section(gel, problem, scene.fibers is not None)
            if layout.second_cell_distance:
                metrics.update(comm.bcast(midway(section, g.thickness) if comm.rank == 0 else None, root=0))
        record = run_record(scene.physics(), comm.size)
        reach = 2.0 * max(extent)  # the pictures show the cell(s) and as far again around them
        on_rank0(comm, write_cell_results, out, scene, gel.lines, metrics, record, profiles, section, reach)
        if scene.outputs.pictures:
            from fenicsfiber.io.pictures import displacement_picture

            x, y, z = gel.lines
            box = (max(x[0], -reach), min(x[-1], reach), max(y[0], -reach), min(y[-1], reach), z[0], z[-1])
            displacement_picture(problem.u, out / "displacement.png",
                                 f"{scene.name}: displacement magnitude (µm) seen from above, h = {g.thickness:g} µm",
                                 bounds=box)
        problem.destroy()
    return metrics
