"""Run a validated scene: build only what it names, solve, write what it asks for.

Outputs go to ``<output.directory>/<name>[_h<thickness>]/``: ``metrics.json`` (and
``.csv``), ``fields.xdmf`` and PNG pictures; a failed run writes ``status.json``
with the message and keeps the fields of the last converged step.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from mpi4py import MPI

from fenicsfiber.errors import ConvergenceError
from fenicsfiber.provenance import run_record
from fenicsfiber.io.tables import write_csv, write_json
from fenicsfiber.problem.hyperelastic import HyperelasticProblem
from fenicsfiber.problem.load_stepping import solve_load_path


class Progress:
    """A tqdm bar over the load factor on rank 0 with a one-line summary per step."""

    def __init__(self, comm, steps: int, label: str, enabled: bool):
        self.steps, self.done, self.bar = steps, 0.0, None
        if enabled and comm.rank == 0:
            from tqdm import tqdm

            self.bar = tqdm(total=steps, desc=label, unit="step", file=sys.stderr,
                            bar_format="{l_bar}{bar}| {n:.1f}/{total} [{elapsed}<{remaining}]")

    def step(self, result) -> None:
        if self.bar is None:
            return
        self.bar.update(result.load_factor * self.steps - self.done)
        self.done = result.load_factor * self.steps
        self.bar.write(
            f"  load {result.load_factor:7.4f}  newton {result.iterations:2d}  "
            f"|R| {result.residual:.2e}" + (f"  after {result.cutbacks} cut-back(s)" if result.cutbacks else "")
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def build_material(scene, domain):
    """The scene's constitutive model: a UFL continuum energy, or networks at the Gauss points."""
    if scene.fibers is None:
        return scene.material
    from fenicsfiber.scenes.fiber_model import network_material

    return network_material(scene, domain)


def _rank0(comm, action, *args):
    if comm.rank == 0:
        action(*args)


def run_traction(scene, comm=MPI.COMM_WORLD, progress: bool = True) -> dict:
    """The gel cell-traction run at ``scene.geometry.thickness``; returns the metrics."""
    from fenicsfiber.analysis.traction import top_surface_profile, traction_metrics
    from fenicsfiber.mesh import build_gel_mesh
    from fenicsfiber.problem.loads import gel_traction

    g, outputs = scene.geometry, scene.outputs
    out = scene.output_dir / f"{scene.name}_h{g.thickness:g}"
    start = time.perf_counter()
    gel = build_gel_mesh(g, comm)
    dirichlet, point_loads = gel_traction(gel, scene.loading.total_force)
    problem = HyperelasticProblem(gel.mesh, build_material(scene, gel.mesh), dirichlet, point_loads, scene.solver)
    sampler = writer = None
    if outputs.stress:
        from fenicsfiber.analysis.stress import StressSampler

        sampler = StressSampler(problem)
    if outputs.xdmf:
        from fenicsfiber.io.xdmf import FieldWriter

        out.mkdir(parents=True, exist_ok=True)
        writer = FieldWriter(out / "fields.xdmf", problem, with_stress=sampler is not None)

    bar = Progress(comm, scene.loading.steps, f"h={g.thickness:g} µm", progress)

    def on_step(result):
        bar.step(result)
        if writer is not None:
            cell_stress = sampler.cell_average(sampler.gauss()) if sampler is not None else None
            writer.write(result.load_factor, cell_stress)
            if scene.fibers is not None and result.load_factor >= 1.0 - 1e-12:
                _, (alpha, delta, direction) = microstructure()
                writer.write_cell_fields(1.0, {"alpha": alpha, "delta_alpha": delta,
                                               "alignment_direction": direction})

    cache = {}

    def microstructure():
        if "value" not in cache:
            from fenicsfiber.analysis.microstructure import microstructure_metrics

            material = problem.material
            cache["value"] = microstructure_metrics(gel, material, material.deformation_gradient())
        return cache["value"]

    try:
        history = solve_load_path(problem, scene.loading.steps, scene.loading.max_cutbacks, on_step)
    except ConvergenceError as err:
        force = scene.loading.total_force
        err = ConvergenceError(f"{err} (cell force reached: {err.last_converged_load * force:.4g} of {force:.4g} nN)",
                               err.last_converged_load)
        _rank0(comm, write_json, out / "status.json", {"converged": False, "message": str(err),
                                                       "last_converged_load": err.last_converged_load,
                                                       "scene_fingerprint": scene.fingerprint,
                                                       **run_record(scene.physics(), comm.size)})
        raise err from None
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    solve_time = time.perf_counter() - start

    metrics = {"scene": scene.name, "model": scene.model, "scene_fingerprint": scene.fingerprint, "converged": True,
               "load_steps": len(history), "newton_iterations": int(sum(r.iterations for r in history)),
               "cells": gel.mesh.topology.index_map(3).size_global, "ranks": comm.size,
               "wall_time_s": solve_time}
    if outputs.metrics:
        gauss = sampler.gauss() if sampler is not None else None
        nodal = sampler.nodal(gauss) if sampler is not None else None
        metrics.update(traction_metrics(gel, problem.u, nodal, gauss, scene.loading.total_force))
        if scene.fibers is not None:
            metrics.update(microstructure()[0])
            metrics.update(problem.material.solver_summary())
    profile = top_surface_profile(gel, problem.u) if (outputs.metrics or outputs.pictures) else None
    if outputs.pictures:
        from fenicsfiber.io.pictures import displacement_picture, profile_picture

        displacement_picture(problem.u, out / "displacement.png", f"{scene.name}: displacement magnitude (µm), h = {g.thickness:g} µm")
        if comm.rank == 0:
            profile_picture({scene.model: (profile[:, 0], profile[:, 1])}, (g.fa_start, g.fa_end),
                            out / "top_surface_displacement.png", f"top surface, h = {g.thickness:g} µm")
    record = run_record(scene.physics(), comm.size)
    if comm.rank == 0:
        if outputs.metrics:
            write_json(out / "metrics.json", {**metrics, **record})
            write_csv(out / "metrics.csv", [metrics])
            write_csv(out / "top_surface_profile.csv",
                      [{"x_um": x, "u_magnitude_um": u} for x, u in profile])
        write_json(out / "status.json", {"converged": True, "scene_fingerprint": scene.fingerprint, **record})
    metrics["top_surface_profile"] = None if profile is None else profile.tolist()
    problem.destroy()
    return metrics


def run_shear(scene, comm=MPI.COMM_WORLD, progress: bool = True) -> dict:
    """Simple shear of a block to ``loading.max_shear_strain``; τ(γ) from the top-face reaction."""
    from dolfinx import fem, mesh as dmesh

    from fenicsfiber.analysis.paper import SHEAR_TARGET
    from fenicsfiber.problem.loads import simple_shear

    a, n = scene.geometry.size, scene.geometry.cells
    domain = dmesh.create_box(comm, [[0.0, 0.0, 0.0], [a, a, a]], [n, n, n], dmesh.CellType.hexahedron)
    problem = HyperelasticProblem(domain, build_material(scene, domain),
                                  simple_shear(domain, scene.loading.max_shear_strain), None, scene.solver)
    top = fem.locate_dofs_geometrical(problem.V, lambda X: np.isclose(X[1], a))
    top = top[top < problem.V.dofmap.index_map.size_local]
    curve = [(0.0, 0.0)]
    bar = Progress(comm, scene.loading.steps, scene.name, progress)

    def on_step(result):
        bar.step(result)
        force = problem.internal_force()
        reaction = comm.allreduce(float(force.array[3 * top].sum()), op=MPI.SUM)
        force.destroy()
        curve.append((result.load_factor * scene.loading.max_shear_strain, reaction / a**2 * 1e3))

    try:
        solve_load_path(problem, scene.loading.steps, scene.loading.max_cutbacks, on_step)
    finally:
        bar.close()
        problem.destroy()
    gamma, tau = np.array(curve).T
    result = {"scene": scene.name, "shear_strain": gamma.tolist(), "shear_stress_Pa": tau.tolist()}
    if comm.rank == 0 and (scene.outputs.metrics or scene.outputs.pictures):
        out = scene.output_dir / scene.name
        if scene.outputs.metrics:
            write_csv(out / "shear_curve.csv", [{"shear_strain": g_, "shear_stress_Pa": t_}
                                                for g_, t_ in zip(gamma, tau)])
            write_json(out / "shear_curve.json", result)
        if scene.outputs.pictures:
            from fenicsfiber.io.pictures import curve_picture

            target = np.array(SHEAR_TARGET).T
            label = scene.model if scene.fibers is not None else f"{scene.model} ({type(scene.material).__name__})"
            curve_picture({label: (gamma, tau)}, out / "shear_curve.png",
                          "shear strain γ", "shear stress τ (Pa)", "simple shear", {"fibrin target": target})
    return result


def run_scene(scene, comm=MPI.COMM_WORLD, progress: bool = True) -> dict:
    if scene.geometry.__class__.__name__ == "GelGeometry":
        return run_traction(scene, comm, progress)
    return run_shear(scene, comm, progress)
