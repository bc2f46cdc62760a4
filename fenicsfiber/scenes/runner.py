"""Run a validated scene: build only what it names, solve, write what it asks for.

Outputs go to ``<output.directory>/<name>[_h<thickness>]/``: ``metrics.json`` (and
``.csv``), ``status.json``, ``fields.xdmf``, PNG pictures and, for the report, ``maps.npz``
and ``networks.npz`` (``fenicsfiber.analysis.maps``).  The folder is replaced
whole when a run finishes (``fenicsfiber.io.run_folder``); a failed run leaves it as
it was and writes ``<folder>.failed/`` (``status.json`` with the message, the fields
up to the last converged step).  A traction run saves a checkpoint
(``<folder>.checkpoint/``) every ``output.checkpoint_every`` load steps, removed once
the run is done; ``resume=True`` continues from it.
"""

from __future__ import annotations

import json
import logging
import sys
import time

import numpy as np
from mpi4py import MPI

from fenicsfiber.errors import ConvergenceError
from fenicsfiber.io.checkpoint import Checkpoint
from fenicsfiber.io.run_folder import FolderLock, RunFolder, folder_name
from fenicsfiber.io.tables import write_csv, write_json
from fenicsfiber.parallel import on_rank0
from fenicsfiber.problem.hyperelastic import HyperelasticProblem
from fenicsfiber.problem.load_stepping import LoadPath, solve_load_path
from fenicsfiber.problem.protocols import QuadraturePointMaterial, RestartableMaterial
from fenicsfiber.provenance import run_record
from fenicsfiber.problem.feedback import FeedbackProblem
from fenicsfiber.scenes.loadings import SET_POINTS
from fenicsfiber.scenes.traction_stages import (CheckpointEvery, FieldOutput, Microstructure, Progress, TrackedSteps,
                                                WorkDone, control_metrics, history_metrics, load_control, measure,
                                                unit_force, write_traction_files)

_log = logging.getLogger(__name__)


def build_material(scene, domain, service=None):
    """The scene's constitutive model: a UFL continuum energy, networks at the Gauss
    points (solved by ``service``'s ranks where given), or the scene's plug-in there."""
    if scene.microscale is not None:
        from fenicsfiber.scenes.microscale_model import microscale_material

        return microscale_material(scene, domain)
    if scene.fibers is None:
        return scene.material
    from fenicsfiber.scenes.fiber_model import network_material

    return network_material(scene, domain, service)


def _restartable(material, checkpoint_every: int, comm) -> bool:
    """Whether a checkpoint can hold ``material``'s state: not for a quadrature-point
    material that is no RestartableMaterial (a plug-in model that is no RestartableModel),
    which a resume would continue with its state lost; said on rank 0 where the scene
    asks for checkpoints."""
    if isinstance(material, QuadraturePointMaterial) and not isinstance(material, RestartableMaterial):
        if checkpoint_every and comm.rank == 0:
            _log.warning("no checkpoints for this run: its %s is no RestartableMaterial, whose state a checkpoint "
                         "could save (a plug-in: its model is no RestartableModel, with committed_fields and "
                         "restore_fields)", type(material).__name__)
        return False
    return True


def run_traction(scene, comm=MPI.COMM_WORLD, progress: bool = True, resume: bool = False) -> dict:
    """The gel cell-traction run at ``scene.geometry.thickness``; returns the metrics.
    With ``resume``, continues from the run's checkpoint if there is one.  A fiber scene
    with ``network.parallel = "round_robin"`` on several ranks runs on rank 0 as it would
    on one rank while every rank solves networks (coupling/network_sharing.py); rank 0's
    metrics are returned everywhere."""
    _check_mesh(scene, comm)
    if scene.network is not None and scene.network.parallel == "round_robin" and comm.size > 1:
        from fenicsfiber.coupling.network_sharing import NetworkService, serve_networks

        metrics = None
        if comm.rank == 0:
            with NetworkService(comm) as service:
                metrics = _run_traction(scene, MPI.COMM_SELF, progress, resume, service)
        else:
            serve_networks(comm)  # until rank 0's run ends; its error, if any, ends this rank too
        return comm.bcast(metrics, root=0)
    return _run_traction(scene, comm, progress, resume)


def mesh_estimate(scene) -> tuple[int, int, float]:
    """(cells, nodes, bytes per cell) of the traction scene's gel; SceneError naming the
    estimate and the fields that set it where it would not fit in this machine's memory."""
    from fenicsfiber.mesh.gel import BYTES_PER_CELL, check_mesh_size

    per_cell = BYTES_PER_CELL["fibers" if scene.fibers is not None else "continuum"]
    return (*check_mesh_size(scene.geometry, per_cell), per_cell)


def _check_mesh(scene, comm) -> None:
    """Refuse a gel whose mesh would not fit in memory before anything is made; say the
    size of a large one."""
    from fenicsfiber.mesh.gel import LARGE_MESH_CELLS

    cells, nodes, per_cell = mesh_estimate(scene)
    if cells > LARGE_MESH_CELLS:
        say(comm, f"{folder_name(scene.name, scene.geometry.thickness)}: a large gel mesh, about {cells} cells "
                   f"({nodes} nodes, about {cells * per_cell / 1e9:.2g} GB)")


def _run_traction(scene, comm, progress, resume, service=None) -> dict:
    final = scene.output_dir / folder_name(scene.name, scene.geometry.thickness)
    with FolderLock(final, comm):  # one run at a time in the folder and its checkpoint
        checkpoint = Checkpoint(final, scene.fingerprint, comm)
        with RunFolder(final, comm, lock=False) as out:  # writable, checked before anything is built
            found = checkpoint.exists if resume else False
            if resume and not found:
                say(comm, f"{final.name}: no checkpoint to resume, starting from load 0")
            metrics = _traction(scene, comm, progress, out, checkpoint, found, service)
        checkpoint.remove()
    return metrics


def say(comm, message: str) -> None:
    """A line for the user on stderr (rank 0): what a resume found, a large mesh."""
    if comm.rank == 0:
        print(f"fenicsfiber: {message}", file=sys.stderr, flush=True)


def _traction(scene, comm, progress, out, checkpoint, resume, service=None) -> dict:
    """Build, solve with the step observers, measure, write (rank 0): the stages of a run."""
    from fenicsfiber.mesh import build_gel_mesh
    from fenicsfiber.problem.loads import gel_traction

    g, outputs, loading = scene.geometry, scene.outputs, scene.loading
    start = time.perf_counter()
    ranks = comm.size if service is None else service.comm.size  # the job's, for the records
    gel = build_gel_mesh(g, comm)
    dirichlet, point_loads = gel_traction(gel, unit_force(loading))
    problem = HyperelasticProblem(gel.mesh, build_material(scene, gel.mesh, service), dirichlet, point_loads,
                                  scene.solver)
    control = load_control(scene, gel, problem)  # the problem itself, or a set point / feedback over it
    work = WorkDone(problem)
    restartable = _restartable(problem.material, outputs.checkpoint_every, comm)
    path = checkpoint.load(problem) if resume and restartable else LoadPath()
    if path.extra:
        work.work.restore(path.extra["work"])
        if control is not problem:
            control.restore_control(path.extra["control"])
    resumed_from = path.load
    if resume and restartable:
        say(comm, f"{out.name[:-len('.partial')]}: resuming at load factor {path.load:.6g} "
                   f"({len(path.history)} load steps done)")
    sampler = fields = tracked = microstructure = None
    if outputs.stress:
        from fenicsfiber.analysis.stress import StressSampler

        sampler = StressSampler(problem)
    if scene.fibers is not None:
        microstructure = Microstructure(gel, problem.material)
    observers = [Progress(comm, loading.steps, f"h={g.thickness:g} µm", progress, start=path.load), work]
    if microstructure is not None and outputs.metrics:  # the report's network views (Figs 8–9)
        from fenicsfiber.analysis.maps import TrackedNetworks

        tracked = TrackedNetworks(gel, problem.material)
        observers.append(TrackedSteps(tracked))
    if outputs.xdmf:  # from the resumed step on, after a resume
        fields = FieldOutput(out / "fields.xdmf", problem, sampler, microstructure)
        observers.append(fields)
    if restartable and outputs.checkpoint_every:
        def extra():
            return {"work": work.work.state(), **({} if control is problem else {"control": control.control_state()})}

        observers.append(CheckpointEvery(checkpoint, problem, path, loading.steps, outputs.checkpoint_every, extra))

    def on_step(result):
        for observer in observers:
            observer.step(result)

    # Collective clean-up (closing the XDMF file, destroying PETSc objects) only where every
    # rank is known to be here: after the solve, or after a non-convergence (which every rank
    # sees at once); after any other error it would wait for ever for a rank that is elsewhere.
    try:
        history = solve_load_path(control, loading.steps, loading.max_cutbacks, on_step, path=path)
    except ConvergenceError as err:
        if fields is not None:
            fields.close()  # the fields up to the last converged step
        err = ConvergenceError(f"{err} ({_reached(loading, control, problem, err.last_converged_load)})",
                               err.last_converged_load)
        on_rank0(comm, write_json, out / "status.json", {"converged": False, "message": str(err),
                                                         "last_converged_load": err.last_converged_load,
                                                         "scene_fingerprint": scene.fingerprint,
                                                         **run_record(scene.physics(), ranks)})
        raise err from None
    finally:
        observers[0].close()
    if fields is not None:
        fields.close()
    metrics = {"scene": scene.name, "model": scene.model, "scene_fingerprint": scene.fingerprint, "converged": True,
               **history_metrics(history), "cells": gel.mesh.topology.index_map(3).size_global, "ranks": ranks,
               "wall_time_s": time.perf_counter() - start, "resumed_from_load_factor": resumed_from}
    metrics.update(control_metrics(loading, control, problem, work.work.work))
    results = measure(scene, gel, problem, sampler, microstructure, tracked, metrics["cell_force_nN"])
    metrics.update(results.metrics)
    if isinstance(control, FeedbackProblem):
        results.feedback = control.series
    if outputs.pictures:
        _traction_pictures(scene, problem, results.profile, out, comm)
    on_rank0(comm, write_traction_files, out, outputs, metrics, run_record(scene.physics(), ranks), results)
    problem.destroy()
    return metrics


def _reached(loading, control, problem, last_load: float) -> str:
    """How far a stopped traction run got, in the loading's own terms."""
    if control is problem:
        force = loading.total_force
        return f"cell force reached: {last_load * force:.4g} of {force:.4g} nN"
    if isinstance(control, FeedbackProblem):
        return (f"the feedback reached t = {control.time:.4g} of {loading.duration:.4g} s at a cell force of "
                f"{control.force:.4g} nN")
    return (f"set point reached: {loading.set_point} {last_load * loading.target:.4g} of {loading.target:.4g} "
            f"{SET_POINTS[loading.set_point]}, at a cell force of {control.force:.4g} nN")


def _traction_pictures(scene, problem, profile, out, comm) -> None:
    from fenicsfiber.io.pictures import displacement_picture, profile_picture

    g = scene.geometry
    displacement_picture(problem.u, out / "displacement.png",
                         f"{scene.name}: displacement magnitude (µm), h = {g.thickness:g} µm")
    if comm.rank == 0:
        profile_picture({scene.model: (profile[:, 0], profile[:, 1])}, (g.fa_start, g.fa_end),
                        out / "top_surface_displacement.png", f"top surface, h = {g.thickness:g} µm")


def saved_or_run(scene, comm=MPI.COMM_WORLD, reuse: bool = True, resume: bool = False,
                 progress: bool = True) -> dict:
    """The metrics of traction ``scene``: the saved ones if ``reuse`` and they were made by
    the same physics and code (fingerprint), else a run (continued from its checkpoint
    with ``resume``).  Rank 0's metrics on every rank (wall times differ per rank), as a
    reuse gives."""
    saved = saved_metrics(scene, comm) if reuse else None
    if saved is not None:
        if resume:
            say(comm, f"reusing the finished results in {folder_name(scene.name, scene.geometry.thickness)} "
                       f"(scene fingerprint {scene.fingerprint})")
        return saved
    return comm.bcast(run_traction(scene, comm, progress, resume), root=0)


def saved_metrics(scene, comm=MPI.COMM_WORLD) -> dict | None:
    """The finished traction run's saved metrics if the same physics and code made them
    (fingerprint), else None; read on rank 0, the same on every rank."""
    path = scene.output_dir / folder_name(scene.name, scene.geometry.thickness) / "metrics.json"
    saved = read_saved(path) if comm.rank == 0 else None
    if saved is not None and not (saved.get("converged") and saved.get("scene_fingerprint") == scene.fingerprint):
        saved = None
    return comm.bcast(saved, root=0)


def read_saved(path) -> dict | None:
    """A finished run's saved JSON (metrics, shear curve), or None where there is none
    or it cannot be read: a corrupt file is a run that is not there (said once, with the
    file and what is wrong), which a rerun replaces."""
    try:
        saved = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as err:
        _log.warning("%s cannot be read (%s): taken as no finished run", path, err)
        return None
    if not isinstance(saved, dict):
        _log.warning("%s holds no JSON object: taken as no finished run", path)
        return None
    return saved


def run_shear(scene, comm=MPI.COMM_WORLD, progress: bool = True) -> dict:
    """Simple shear of a block to ``loading.max_shear_strain``; τ(γ) from the top-face reaction."""
    writes = scene.outputs.metrics or scene.outputs.pictures
    if not writes:
        return _shear(scene, comm, progress, None)
    with RunFolder(scene.output_dir / folder_name(scene.name), comm) as out:
        return _shear(scene, comm, progress, out)


def _shear(scene, comm, progress, out) -> dict:
    from dolfinx import fem, mesh as dmesh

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
    problem.destroy()  # collective: not after an error that may have reached one rank only
    gamma, tau = np.array(curve).T
    result = {"scene": scene.name, "shear_strain": gamma.tolist(), "shear_stress_Pa": tau.tolist()}
    if out is not None:
        on_rank0(comm, _write_shear, out, scene, result, run_record(scene.physics(), comm.size))
    return result


def _write_shear(out, scene, result, record) -> None:
    """Rank 0: the shear curve (CSV, JSON with its provenance) and its picture."""
    gamma, tau = result["shear_strain"], result["shear_stress_Pa"]
    if scene.outputs.metrics:
        write_csv(out / "shear_curve.csv", [{"shear_strain": g_, "shear_stress_Pa": t_} for g_, t_ in zip(gamma, tau)])
        write_json(out / "shear_curve.json", {**result, "scene_fingerprint": scene.fingerprint, **record})
    if scene.outputs.pictures:
        from fenicsfiber.analysis.paper import SHEAR_TARGET
        from fenicsfiber.io.pictures import curve_picture

        if scene.microscale is not None:
            label = f"microscale ({scene.microscale.model})"
        else:
            label = scene.model if scene.fibers is not None else f"{scene.model} ({type(scene.material).__name__})"
        curve_picture({label: (gamma, tau)}, out / "shear_curve.png", "shear strain γ", "shear stress τ (Pa)",
                      "simple shear", {"fibrin target": np.array(SHEAR_TARGET).T})


def run_scene(scene, comm=MPI.COMM_WORLD, progress: bool = True, resume: bool = False) -> dict:
    """Run ``scene``; with ``resume`` a traction scene whose finished results match is
    not run again, and an unfinished one continues from its checkpoint."""
    from fenicsfiber.mesh.gel import GelGeometry

    if isinstance(scene.geometry, GelGeometry):
        return saved_or_run(scene, comm, reuse=resume, resume=resume, progress=progress)
    if scene.cell is not None:
        from fenicsfiber.scenes.cell_scene import run_cell

        return run_cell(scene, comm, progress)
    return run_shear(scene, comm, progress)
