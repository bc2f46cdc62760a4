"""Linear-solve time of MUMPS LU against GMRES + GAMG ("gmres-gamg") (rigid-body near-null space) as the
continuum gel mesh is refined.

For each refinement (the element sizes divided by 1, 2, 4, …) one load step of the
continuum traction scene (h = 200 µm by default) is solved with each solver; the table
gives the cells, dofs, Newton iterations, the seconds in KSPSolve (PETSc's own event
timers, KSPSolve + PCSetUp) and ū_FA (equal to the solver tolerance).

    .venv/bin/mpirun -n 2 .venv/bin/python benchmarks/linear_solver.py [--refine 1 2 4] [--thickness 200]

Writes benchmarks/linear_solver.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

from fenicsfiber.io.tables import format_table
from fenicsfiber.scenes import load_scene
from fenicsfiber.scenes.runner import run_traction

REPO = Path(__file__).resolve().parents[1]
SOLVERS = {
    "mumps": {},
    "gmres-gamg": {"ksp_type": "gmres", "pc_type": "gamg", "ksp_rtol": 1e-10, "ksp_max_it": 1000},
}


def ksp_seconds() -> float:
    """KSPSolve plus PCSetUp: MUMPS factorises (and GAMG builds its hierarchy) in PCSetUp,
    which PETSc logs outside KSPSolve."""
    return sum(float(PETSc.Log.Event(e).getPerfInfo()["time"]) for e in ("KSPSolve", "PCSetUp"))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--refine", type=float, nargs="+", default=[1.0, 2.0, 4.0])
    parser.add_argument("--thickness", type=float, default=200.0)
    parser.add_argument("--output", default=str(REPO / "benchmarks" / "linear_solver.json"))
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    PETSc.Log.begin()
    records = []
    for refine in args.refine:
        for name, options in SOLVERS.items():
            scene = load_scene(REPO / "demos" / "continuum_sweep.toml", {
                "name": f"linear_{name}_{refine:g}", "geometry.thickness": args.thickness,
                "geometry.fine_size": 0.6 / refine, "geometry.coarse_size": 4.0 / refine,
                "loading.steps": 1, "output.xdmf": False, "output.pictures": False, "output.stress": False,
                "output.checkpoint_every": 0, "output.directory": "/tmp/fenicsfiber-benchmark/linear",
                **{f"solver.petsc_options.{k}": v for k, v in options.items()}})
            before, start = ksp_seconds(), time.perf_counter()
            m = run_traction(scene, comm, progress=False)
            records.append({"refine": refine, "solver": name, "cells": m["cells"],
                            "newton_iterations": m["newton_iterations"],
                            "ksp_seconds": comm.allreduce(ksp_seconds() - before, op=MPI.MAX),
                            "wall_time_s": time.perf_counter() - start,
                            "fa_displacement_um": m["fa_displacement_mean_um"]})
            if comm.rank == 0:
                print(f"  refine {refine:g} {name:11s} {records[-1]['ksp_seconds']:8.2f} s in KSPSolve", flush=True)
    if comm.rank == 0:
        print(format_table(["refine", "solver", "cells", "Newton", "KSPSolve+PCSetUp s", "wall s", "u_FA um"],
                           [[r["refine"], r["solver"], r["cells"], r["newton_iterations"], r["ksp_seconds"],
                             r["wall_time_s"], r["fa_displacement_um"]] for r in records]))
        Path(args.output).write_text(json.dumps({"ranks": comm.size, "thickness_um": args.thickness,
                                                 "records": records}, indent=2) + "\n")
        print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
