"""A whole cell on a 3D gel (docs/model.md §8): the continuum against Cerruti's
half-space solution as the mesh is refined, and the far-field decay exponent and sensing
depth of each model on a thin and a thick gel, with wall times.

    .venv/bin/python benchmarks/cell.py --part cerruti|decay|solver|pair|all
    NUMBA_NUM_THREADS=1 .venv/bin/mpirun -n 2 .venv/bin/python benchmarks/cell.py --part decay --thickness 6

- cerruti: 0.6 pN per adhesion (linear) on demos/cell_continuum.toml's cell, 100 µm deep;
  the relative L2 error of the surface displacement at ≥ 3 adhesion sizes from every
  adhesion (and within L/4 of the centre) against the superposed point forces, at fine
  sizes 2, 1 and 0.5 µm (and the test's coarser grading at 0.5 µm).
- decay: the layout of demos/cell_delaunay.toml (4 adhesions of 6 nN on a 12 µm disc,
  here on a 180 µm block) for the continuum (the paper's Yeoh), Delaunay and growth at
  h = 6 µm (the cell's radius) and 50 µm: n of |u| ∝ r^−n over r ∈ [13, 45] µm, the
  depth of |u| ≥ 0.1 µm, |u| at the surface 10 µm beyond the rim, wall time.
- solver: the continuum demo with MUMPS (the default) and with GMRES + GAMG and the
  rigid-body near-null space (to 1e-12 and to 1e-8), side by side, at ``--fine`` sizes.
- largest (``--models delaunay``): the largest case run here, ``LARGEST``, with its peak
  memory per rank.
- pair: two cells of the decay layout at ``--distance`` µm, centre to centre, on the
  first ``--thickness``: |u|, σ1 and (fiber models) Δα midway between them.

Writes benchmarks/cell.json (a rerun's rows replace the same rows of its part) and prints the
tables.
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fenicsfiber.errors import ConvergenceError
from fenicsfiber.io.tables import format_table
from fenicsfiber.scenes.cell_scene import run_cell
from fenicsfiber.scenes.schema import parse_scene

REPO = Path(__file__).resolve().parents[1]
WORK = Path("/tmp/fenicsfiber-benchmark/cell")
OUT = REPO / "benchmarks" / "cell.json"
QUIET = {"output.xdmf": False, "output.pictures": False}
DECAY_LAYOUT = "cell_delaunay.toml"
GAMG = {"ksp_type": "gmres", "pc_type": "gamg", "ksp_rtol": 1e-12, "ksp_max_it": 500}
#: inexact Newton: the linear solve only as accurate as the step needs
GAMG_INEXACT = {**GAMG, "ksp_rtol": 1e-8}


#: The fields that name a row of a part: a rerun replaces the rows it ran again.
IDENTITY = {"largest": ("model", "ranks"), "decay": ("model", "h_um"), "solver": ("solver", "fine_um"), "pair": ("model", "d_um", "h_um")}


def scene_of(demo: str, overrides: dict, raw_update=None, name=None):
    raw = tomllib.loads((REPO / "demos" / demo).read_text())
    for section, values in (raw_update or {}).items():
        if values is None:
            raw.pop(section, None)
        else:
            raw[section] = values
    return parse_scene(raw, {**QUIET, "output.directory": str(WORK), **({"name": name} if name else {}),
                             **overrides}, base=REPO / "demos")


def cerruti_rows() -> list[dict]:
    from fenicsfiber.analysis.cell import top_surface_nodes
    from fenicsfiber.analysis.cerruti import surface_displacement
    from fenicsfiber.mesh.cell_gel import build_cell_gel
    from fenicsfiber.problem.cell_loads import cell_traction, kept
    from fenicsfiber.problem.hyperelastic import HyperelasticProblem
    from fenicsfiber.problem.load_stepping import solve_load_path
    from fenicsfiber.scenes.cell_scene import model_mirrors
    from fenicsfiber.scenes.runner import build_material

    rows = []
    for fine, coarse, rate, depth in ((2.0, 12.0, 1.3, 2.0), (1.0, 12.0, 1.3, 2.0), (0.5, 12.0, 1.3, 2.0),
                                      (0.5, 20.0, 1.5, 1.0)):
        scene = scene_of("cell_continuum.toml", {"geometry.thickness": 100.0, "geometry.fine_size": fine,
                                                 "geometry.coarse_size": coarse, "geometry.growth_rate": rate,
                                                 "geometry.refined_depth": depth, "cell.adhesion_force": 6e-4,
                                                 "loading.steps": 1, "preset": "paper"})
        start = time.perf_counter()
        mirrors = model_mirrors(scene)
        gel = build_cell_gel(scene.geometry, scene.cell.extent, mirrors)
        dirichlet, loads, _ = cell_traction(gel, kept(scene.cell.build(), mirrors, 1e-6))
        problem = HyperelasticProblem(gel.mesh, build_material(scene, gel.mesh), dirichlet, loads, scene.solver)
        solve_load_path(problem, 1)
        surface = top_surface_nodes(gel, problem.u)
        problem.destroy()
        if MPI.COMM_WORLD.rank:
            continue
        adhesions = scene.cell.build()
        sources, forces = np.array([a.centre for a in adhesions]), np.array([a.force for a in adhesions])
        xy, u = surface[:, :2], surface[:, 2:]
        apart = np.abs(xy[:, None, :] - sources[None]).max(axis=2).min(axis=1) >= 3 * scene.cell.adhesion_size
        compared = apart & (np.linalg.norm(xy, axis=1) <= 0.25 * scene.geometry.lateral_size)
        ref = surface_displacement(xy[compared], sources, forces, scene.material.initial_shear_modulus,
                                   scene.material.nu)
        rows.append({"fine_um": fine, "coarse_um": coarse, "growth_rate": rate,
                     "cells": gel.mesh.topology.index_map(3).size_global, "points": int(compared.sum()),
                     "error": float(np.linalg.norm(u[compared] - ref) / np.linalg.norm(ref)),
                     "error_horizontal": float(np.linalg.norm(u[compared, :2] - ref[:, :2])
                                               / np.linalg.norm(ref[:, :2])),
                     "wall_s": time.perf_counter() - start})
        print(rows[-1], flush=True)
    return rows


def model_scene(model: str, overrides: dict, name: str):
    """The decay layout (demos/cell_delaunay.toml's cell) for ``model``: the fiber models
    with their demos' fits, the continuum with the paper's Yeoh parameters."""
    demo = DECAY_LAYOUT if model != "growth" else "cell_growth.toml"
    update = None
    if model == "continuum":  # the paper's Yeoh continuum on the same block and cell
        update = {"model": "continuum", "fibers": None, "network": None,
                  "material": {"type": "yeoh", "C10": 0.130, "C20": 0.120, "C30": 0.125, "nu": 0.49}}
    return scene_of(demo, overrides, update, name=name)


def decay_rows(models, thicknesses, lateral: float) -> list[dict]:
    rows = []
    for model in models:
        for h in thicknesses:
            scene = model_scene(model, {"geometry.thickness": h, "geometry.lateral_size": lateral}, f"{model}_decay")
            start = time.perf_counter()
            metrics = run_cell(scene, progress=False)
            rows.append({"model": model, "h_um": h, "ranks": MPI.COMM_WORLD.size, "cells": metrics["cells"],
                         "decay_exponent": metrics["decay_exponent"], "sensing_depth_um": metrics["sensing_depth_um"],
                         "surface_max_um": metrics["surface_displacement_max_um"],
                         "newton": metrics["newton_iterations"], "wall_s": time.perf_counter() - start})
            if MPI.COMM_WORLD.rank == 0:
                print(rows[-1], flush=True)
    return rows


def pair_rows(models, distances, thickness: float, lateral: float) -> list[dict]:
    """Two cells of the decay layout ``d`` µm apart: |u|, σ1 and Δα midway, per d."""
    rows = []
    for model in models:
        for d in distances:
            scene = model_scene(model, {"geometry.thickness": thickness, "geometry.lateral_size": lateral,
                                        "cell.second_cell_distance": d}, f"{model}_pair")
            start = time.perf_counter()
            metrics = run_cell(scene, progress=False)
            rows.append({"model": model, "d_um": d, "h_um": thickness, "cells": metrics["cells"],
                         "midway_u_um": metrics["midway_displacement_um"], "midway_s1_Pa": metrics["midway_s1_Pa"],
                         "midway_delta_alpha": metrics.get("midway_delta_alpha"),
                         "newton": metrics["newton_iterations"], "wall_s": time.perf_counter() - start})
            if MPI.COMM_WORLD.rank == 0:
                print(rows[-1], flush=True)
    return rows


#: The largest case run here: Delaunay under the decay layout's cell on the thick gel,
#: 0.5 µm elements over the cell graded at 1.15 to 6 µm (38 663 elements, 309 304 networks).
LARGEST = {"geometry.thickness": 50.0, "geometry.lateral_size": 180.0, "geometry.fine_size": 0.5,
           "geometry.growth_rate": 1.15, "geometry.coarse_size": 6.0}


def largest_rows(model: str) -> list[dict]:
    """One large run: its size, wall time, Newton iterations and peak memory per rank."""
    import resource

    scene = model_scene(model, LARGEST, f"{model}_largest")
    start = time.perf_counter()
    metrics = run_cell(scene, progress=MPI.COMM_WORLD.rank == 0)
    peak = MPI.COMM_WORLD.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, op=MPI.MAX)
    networks = 8 * metrics["cells"] if scene.fibers is not None else 0
    row = {"model": model, "ranks": MPI.COMM_WORLD.size, "cells": metrics["cells"], "networks": networks,
           "newton": metrics["newton_iterations"], "load_steps": metrics["load_steps"],
           "decay_exponent": metrics["decay_exponent"], "sensing_depth_um": metrics["sensing_depth_um"],
           "wall_s": time.perf_counter() - start, "peak_memory_gb_per_rank": peak / 1e9}
    if MPI.COMM_WORLD.rank == 0:
        print(row, flush=True)
    return [row]


def solver_rows(fine_sizes) -> list[dict]:
    rows = []
    for fine in fine_sizes:
        for label, options in (("mumps", {}), ("gmres+gamg", GAMG), ("gmres+gamg rtol 1e-8", GAMG_INEXACT)):
            scene = scene_of("cell_continuum.toml", {"geometry.fine_size": fine,
                                                     **{f"solver.petsc_options.{k}": v for k, v in options.items()}},
                             name=f"solver_{label.replace('+', '_').replace(' ', '_')}")
            start = time.perf_counter()
            try:
                metrics = run_cell(scene, progress=False)
            except ConvergenceError as err:  # a row that says so: the linear solver may give up
                rows.append({"solver": label, "fine_um": fine, "ranks": MPI.COMM_WORLD.size, "cells": None,
                             "surface_max_um": None, "newton": None, "wall_s": time.perf_counter() - start,
                             "failed": str(err)[:120]})
            else:
                rows.append({"solver": label, "fine_um": fine, "ranks": MPI.COMM_WORLD.size,
                             "cells": metrics["cells"], "surface_max_um": metrics["surface_displacement_max_um"],
                             "newton": metrics["newton_iterations"], "wall_s": time.perf_counter() - start,
                             "failed": ""})
            if MPI.COMM_WORLD.rank == 0:
                print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["cerruti", "decay", "solver", "pair", "largest", "all"], default="all")
    parser.add_argument("--models", nargs="+", default=["continuum", "delaunay", "growth"])
    parser.add_argument("--thickness", nargs="+", type=float, default=[6.0, 50.0])
    parser.add_argument("--distance", nargs="+", type=float, default=[16.0, 24.0, 36.0, 54.0],
                        help="the pair part's centre-to-centre distances (µm)")
    parser.add_argument("--fine", nargs="+", type=float, default=[1.0], help="the solver part's fine sizes (µm)")
    parser.add_argument("--lateral", type=float, default=180.0, help="the block's side (µm): 15 cell radii each side")
    args = parser.parse_args()
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    parts = ["cerruti", "decay", "solver", "pair"] if args.part == "all" else [args.part]
    for part in parts:
        rows = {"cerruti": cerruti_rows, "solver": lambda: solver_rows(args.fine),
                "decay": lambda: decay_rows(args.models, args.thickness, args.lateral),
                "pair": lambda: pair_rows(args.models, args.distance, args.thickness[0], args.lateral),
                "largest": lambda: largest_rows(args.models[0])}[part]()
        if MPI.COMM_WORLD.rank == 0 and rows:
            key = part if MPI.COMM_WORLD.size == 1 else f"{part}_{MPI.COMM_WORLD.size}_ranks"
            # a rerun replaces its own rows (same model and thickness, solver and size, ...)
            same = IDENTITY.get(part, ())
            ran = {tuple(r[f] for f in same) for r in rows}
            data[key] = [r for r in data.get(key, []) if same and tuple(r.get(f) for f in same) not in ran] + rows
            OUT.write_text(json.dumps(data, indent=1) + "\n")
            print(format_table(list(rows[0]), [list(r.values()) for r in rows]))


if __name__ == "__main__":
    main()
