"""Continuum FA displacement and principal stress against run time over mesh refinement.

For h = 10 and 30 µm, runs the paper's traction scene at refinement levels that
scale the fine (FA) and coarse element sizes together, takes the error against the
finest level, prints a table and writes benchmarks/continuum_error_vs_time.json.

    .venv/bin/python benchmarks/continuum_error_vs_time.py [--levels 2.5 1.667 1 0.5 0.25]

A level is the factor on the default sizes (0.6 µm fine, 4 µm coarse); the FA edges
stay node lines at every level used here (6 µm / (0.6·factor) is an integer).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mpi4py import MPI

from fenicsfiber.io.tables import format_table
from fenicsfiber.scenes import load_scene
from fenicsfiber.scenes.runner import run_traction

REPO = Path(__file__).resolve().parents[1]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels", type=float, nargs="+", default=[2.5, 5 / 3, 1.0, 0.5, 0.25])
    parser.add_argument("--thickness", type=float, nargs="+", default=[10.0, 30.0])
    parser.add_argument("--integration", default="reduced", choices=["full", "reduced"])
    parser.add_argument("--output", default=str(REPO / "benchmarks" / "continuum_error_vs_time.json"))
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    base = load_scene(REPO / "demos" / "continuum_sweep.toml")  # its geometry: the sizes scaled below
    records = []
    for h in args.thickness:
        for level in sorted(args.levels, reverse=True):
            g = base.geometry
            scene = load_scene(REPO / "demos" / "continuum_sweep.toml", {
                "preset": "paper", "geometry.thickness": h, "geometry.fine_size": g.fine_size * level,
                "geometry.coarse_size": g.coarse_size * level, "output.xdmf": False, "output.pictures": False,
                "output.directory": "/tmp/fenicsfiber-benchmark", "solver.volumetric_integration": args.integration,
            })
            start = time.perf_counter()
            m = run_traction(scene, comm, progress=False)
            records.append({
                "thickness_um": h, "level": level, "fine_size_um": scene.geometry.fine_size,
                "cells": m["cells"], "fa_nodes": m["fa_nodes"], "wall_time_s": time.perf_counter() - start,
                "newton_iterations": m["newton_iterations"],
                "fa_displacement_um": m["fa_displacement_mean_um"],
                "fa_stress_nodal_Pa": m["fa_principal_stress_nodal_mean_Pa"],
                "fa_stress_gauss_Pa": m["fa_principal_stress_gauss_mean_Pa"],
            })
    for h in args.thickness:
        rows = [r for r in records if r["thickness_um"] == h]
        finest = min(rows, key=lambda r: r["level"])
        for r in rows:
            r["displacement_error_vs_finest"] = abs(r["fa_displacement_um"] / finest["fa_displacement_um"] - 1)
            r["stress_error_vs_finest"] = abs(r["fa_stress_gauss_Pa"] / finest["fa_stress_gauss_Pa"] - 1)
        for coarse, fine in zip(rows, rows[1:]):
            fine["displacement_change_from_coarser"] = abs(fine["fa_displacement_um"] / coarse["fa_displacement_um"] - 1)
    if comm.rank == 0:
        headers = ["h um", "level", "fine um", "cells", "FA nodes", "time s", "u_FA um", "err u", "change u",
                   "s1 nodal Pa", "s1 gauss Pa", "err s1(gauss)"]
        print(format_table(headers, [[r["thickness_um"], r["level"], r["fine_size_um"], r["cells"], r["fa_nodes"],
                                      r["wall_time_s"], r["fa_displacement_um"], r["displacement_error_vs_finest"],
                                      r.get("displacement_change_from_coarser"), r["fa_stress_nodal_Pa"],
                                      r["fa_stress_gauss_Pa"], r["stress_error_vs_finest"]] for r in records]))
        for h in args.thickness:
            rows = [r for r in records if r["thickness_um"] == h]
            # the paper's criterion: refine until the next refinement changes ū_FA by < 1 %
            chosen = next((coarse for coarse, fine in zip(rows, rows[1:])
                           if fine["displacement_change_from_coarser"] < 0.01), None)
            default = next((r for r in rows if r["level"] == 1.0), None)
            print(f"h = {h:g} µm: the < 1 % criterion picks "
                  + (f"fine size {chosen['fine_size_um']:.3g} µm" if chosen else "no tested level")
                  + (f"; the default 0.6 µm (the paper's 22 FA nodes) is {default['displacement_error_vs_finest']:.2%}"
                     f" from the finest level" if default else ""))
        print("Point loads make the FA stress mesh-dependent: it does not converge under refinement.")
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"integration": args.integration, "ranks": comm.size, "records": records}, indent=2))
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
