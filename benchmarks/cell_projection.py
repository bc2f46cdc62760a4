"""A whole cell on a 3D gel of fiber networks, projected to many ranks from the cell
scene's own measured rates (benchmarks/cell.json, written by benchmarks/cell.py).

    .venv/bin/python benchmarks/cell_projection.py [--networks 1e6] [--ranks 64 512]

Measured (the rows it reads):
- decay, 1 and 2 ranks: the wall time of the continuum and of each fiber model on the same
  block, cells and load path; a fiber model's own cost per element and Newton iteration is
  (fiber wall − continuum wall) / (cells × Newton iterations), the continuum's being the
  mesh, assembly and MUMPS.
- solver, 1 and 2 ranks: MUMPS's wall time per Newton iteration on the continuum demo at
  two mesh sizes, hence its growth exponent in the dofs, and its 1 → 2 rank speed-up.

Assumed: the networks' cost per element does not change with the mesh or the rank count
beyond the measured 1 → 2 rank speed-up and the kernel imbalance of 1.15 of the scaling
study; MUMPS keeps its measured exponent and its measured efficiency per doubling of the
ranks; the load path has the decay runs' Newton iterations per model; 8 Gauss points
per element; memory per element as the scene's mesh check budgets it.  Prints a table
and writes benchmarks/cell_projection.json.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from fenicsfiber.io.tables import format_table
from fenicsfiber.mesh.cell_gel import BYTES_PER_CELL

REPO = Path(__file__).resolve().parents[1]
IMBALANCE = 1.15  # the kernel's max/mean over the ranks (docs/studies/scaling.md)


def _row(rows, **match) -> dict:
    found = [r for r in rows if all(r.get(k) == v for k, v in match.items())]
    if not found:
        raise SystemExit(f"benchmarks/cell.json has no row {match}: run benchmarks/cell.py first")
    return found[-1]


def fiber_rates(data: dict, model: str, h: float) -> dict:
    """Seconds per element and Newton iteration of ``model``'s networks, on 1 and 2 ranks."""
    rates = {}
    for key, ranks in (("decay", 1), ("decay_2_ranks", 2)):
        fiber = _row(data[key], model=model, h_um=h)
        continuum = _row(data[key], model="continuum", h_um=h)
        rates[ranks] = (fiber["wall_s"] - continuum["wall_s"]) / (fiber["cells"] * fiber["newton"])
    return {"per_element_iteration_s": rates[1], "speedup_2": rates[1] / rates[2],
            "newton": _row(data["decay"], model=model, h_um=h)["newton"]}


def mumps_model(data: dict) -> dict:
    """MUMPS per Newton iteration: t = t0 (cells / cells0)^p on 1 rank, and its 2-rank speed-up."""
    small, large = (_row(data["solver"], solver="mumps", fine_um=f) for f in (1.0, 0.5))
    per = [r["wall_s"] / r["newton"] for r in (small, large)]
    exponent = math.log(per[1] / per[0]) / math.log(large["cells"] / small["cells"])
    two = _row(data["solver_2_ranks"], solver="mumps", fine_um=0.5)
    return {"t0_s": per[1], "cells0": large["cells"], "exponent": exponent,
            "efficiency_per_doubling": (large["wall_s"] / two["wall_s"]) / 2.0}


def project(data: dict, networks: float, ranks: list[int], h: float) -> dict:
    cells = networks / 8
    mumps = mumps_model(data)
    rows = []
    for model in ("delaunay", "growth"):
        rate = fiber_rates(data, model, h)
        for p in ranks:
            kernel = cells * rate["per_element_iteration_s"] * rate["newton"] / p * IMBALANCE
            efficiency = mumps["efficiency_per_doubling"] ** math.log2(p)
            linear = (mumps["t0_s"] * (cells / mumps["cells0"]) ** mumps["exponent"] * rate["newton"]
                      / (p * efficiency))
            rows.append({"model": model, "ranks": p, "cells": int(cells), "networks/rank": int(networks / p),
                         "kernel_h": kernel / 3600, "mumps_h": linear / 3600, "total_h": (kernel + linear) / 3600,
                         "memory_gb_per_rank": cells * BYTES_PER_CELL["fibers"] / p / 1e9})
    return {"assumptions": {"networks": networks, "cells": int(cells), "thickness_um": h, "imbalance": IMBALANCE,
                            "mumps": mumps, **{m: fiber_rates(data, m, h) for m in ("delaunay", "growth")}},
            "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", type=float, default=1e6)
    parser.add_argument("--ranks", nargs="+", type=int, default=[64, 512])
    parser.add_argument("--thickness", type=float, default=6.0, help="the decay rows' h to take the rates from")
    args = parser.parse_args()
    data = json.loads((REPO / "benchmarks" / "cell.json").read_text())
    projection = project(data, args.networks, args.ranks, args.thickness)
    (REPO / "benchmarks" / "cell_projection.json").write_text(json.dumps(projection, indent=1) + "\n")
    print(json.dumps(projection["assumptions"], indent=1))
    rows = projection["rows"]
    print(format_table(list(rows[0]), [list(r.values()) for r in rows]))


if __name__ == "__main__":
    main()
