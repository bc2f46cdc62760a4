"""The two mesh layouts side by side: what the local layout saves and what it moves.

For each model and thickness, the traction scene under the default preset with
``geometry.layout`` "tensor" and "local" (everything else equal; fiber models with
``network.placement = "position"``, so that both layouts hold the same networks in their
common refined patch, the FA's among them: under the default "cell" rule another layout
is another draw of them, whose spread is the seed floor, not the mesh's error): cells, network
iterations, wall time, and the local layout's relative difference in ū_FA, σ1_FA (nodal
mean), Δα over the top block and the |u| ≥ 0.9 µm depth.  Prints a table and writes
benchmarks/mesh_layout_<models>.json.

    NUMBA_NUM_THREADS=1 .venv/bin/mpirun -n 2 .venv/bin/python benchmarks/mesh_layout.py \\
        [--models continuum delaunay growth] [--thickness 10 30 50 200] [--work /tmp/fenicsfiber-layout]

Runs are saved under --work in folders named by their physics fingerprint and reused
when the same physics and code made them (a killed study reruns only what is missing).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mpi4py import MPI

from fenicsfiber.io.tables import format_table
from traction_metrics import METRICS, relative_difference, saved_or_run_by_physics

REPO = Path(__file__).resolve().parents[1]
SCENES = {"continuum": "continuum_sweep.toml", "delaunay": "delaunay_traction.toml",
          "growth": "growth_traction.toml"}


def run(model: str, thickness: float, layout: str, work: Path, comm) -> dict:
    overrides = {"geometry.thickness": thickness, "geometry.layout": layout, "output.xdmf": False,
                 "output.pictures": False, "output.checkpoint_every": 0, "output.directory": str(work)}
    if model != "continuum":  # the same networks in both layouts' common refined patch
        overrides["network.placement"] = "position"
    metrics = saved_or_run_by_physics(REPO / "demos" / SCENES[model], model, overrides, comm)
    record = {"model": model, "thickness_um": thickness, "layout": layout, "cells": metrics["cells"],
              "wall_time_s": metrics["wall_time_s"], "network_iterations": metrics.get("network_iterations")}
    record.update({short: metrics.get(key) for short, key in METRICS.items()})
    return record


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", choices=list(SCENES), default=["continuum"])
    parser.add_argument("--thickness", type=float, nargs="+", default=[10.0, 30.0, 50.0, 200.0])
    parser.add_argument("--work", default="/tmp/fenicsfiber-layout")
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    rows = []
    for model in args.models:
        for h in args.thickness:
            tensor, local = (run(model, h, layout, Path(args.work), comm) for layout in ("tensor", "local"))
            local.update({f"difference_{k}": relative_difference(local[k], tensor[k]) for k in METRICS})
            local["cells_ratio"] = local["cells"] / tensor["cells"]
            local["wall_time_ratio"] = local["wall_time_s"] / tensor["wall_time_s"]
            rows += [tensor, local]
            if comm.rank == 0:
                print(f"{model} h = {h:g} µm: {tensor['cells']} -> {local['cells']} cells, "
                      f"{tensor['wall_time_s']:.1f} -> {local['wall_time_s']:.1f} s", flush=True)
    if comm.rank == 0:
        locals_ = [r for r in rows if r["layout"] == "local"]
        print(format_table(
            ["model", "h um", "cells tensor / local", "wall s tensor / local", *(f"diff {k}" for k in METRICS)],
            [[r["model"], r["thickness_um"], f"{r['cells'] / r['cells_ratio']:.0f} / {r['cells']}",
              f"{r['wall_time_s'] / r['wall_time_ratio']:.1f} / {r['wall_time_s']:.1f}",
              *(r[f"difference_{k}"] for k in METRICS)] for r in locals_]))
        out = REPO / "benchmarks" / f"mesh_layout_{'_'.join(args.models)}.json"
        out.write_text(json.dumps({"ranks": comm.size, "runs": rows}, indent=2) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
