"""Weak-scaling model of the coupled fiber runs, measured here, projected to a 3D gel with
10⁶ networks on 64 and 512 ranks.

    .venv/bin/python benchmarks/weak_scaling.py             # measure (about 6 min on 2 cores), then project
    .venv/bin/python benchmarks/weak_scaling.py --project   # project again from benchmarks/weak_scaling.json

Measured (each run a fresh ``mpirun -n R`` of this script with ``--measure CASE``):
- Delaunay (h = 10 µm, the paper's mesh, 5 load steps) and growth (h = 5 µm, coarse mesh, 6-network
  library, 3 steps) traction runs on 1 and 2 ranks: wall time, Newton iterations K, network
  evaluations E, kernel seconds (slowest rank, and max/mean over ranks), PETSc's event times of
  the residual and Jacobian assembly, the network state's bytes per point; on 1 rank the network
  Newton iterations of every Gauss point (the cost field) and the cell centres.
- The linear solve alone, in 3D: a cube of the Yeoh gel (12³, 20³, 28³ hexahedra: 6.6k–73k dofs)
  sheared to γ = 0.1 in one load step with MUMPS and with GMRES + GAMG (rigid-body near-null
  space), 2 ranks: KSPSolve seconds per solve and, for GAMG, Krylov iterations per solve (PCApply
  calls). The gel of the paper is one element thick, nearly 2D: its solves say little about 3D.

Model, per rank, for n = N/P networks (c = n/8 hexahedra, d ≈ 3c dofs, N_dof = 3N/8: a 3D block
has about one node per cell), for the paper's 55 load steps with the measured K and E per step:

    T = E·n·(t_kernel·I + t_update) + K·(c·t_assembly + t_linear)

- t_kernel, t_update, t_assembly: seconds per network (per cell) and evaluation (Newton iterate),
  from the 1-rank run; the 1 → 2 rank speed-up is printed beside them as the measured weak-scaling
  check (assembly and the kernel are local: no communication but the ghost exchange).
- I, the kernel's load imbalance (slowest / mean rank): the measured cost field cut into parts of
  equal cell count by recursive coordinate bisection (as a graph partitioner of the macro mesh
  would cut it, blind to the cost), at the part size n of the projection. Assumed: the 3D gel is
  the measured gel tiled, i.e. the same density of hard networks near focal adhesions; a part of
  more than half the measured gel sees the measured 2-part imbalance. Beside it, "balanced": the
  networks dealt to ranks by their last cost (longest first), independent of the macro partition,
  plus the exchange of F, τ and dτ/dF (792 bytes a network, at an assumed 5 GB/s).
- t_linear, GAMG: iterations(N_dof) · (a·d + latency), a = measured seconds per dof and iteration,
  iterations extrapolated as N_dof^γ from the two largest blocks, latency = 6 allreduces per iteration
  (GMRES + 4 multigrid levels) of 2 µs·log2 P each (an InfiniBand-class network, assumed).
  MUMPS: the largest block's seconds per solve, scaled as N_dof² (nested dissection in 3D) and
  divided by P/2 (perfect parallel efficiency: optimistic; its memory is not modelled).

Writes benchmarks/weak_scaling.json (measurements and projection).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
OUTPUT = REPO / "benchmarks" / "weak_scaling.json"
QUIET = {"output.xdmf": False, "output.pictures": False, "output.checkpoint_every": 0}
#: the fiber cases with the macro mesh partitioned (network.parallel): the layout that scales
CASES = {
    "delaunay": ("delaunay_traction.toml", {"geometry.thickness": 10.0, "loading.steps": 5,
                                            "network.parallel": "partition"}),
    "growth": ("growth_traction.toml", {"geometry.thickness": 5.0, "geometry.fine_size": 1.5,
                                        "geometry.coarse_size": 8.0, "network.count": 6, "loading.steps": 3,
                                        "network.parallel": "partition"}),
}
GAMG = {"ksp_type": "gmres", "pc_type": "gamg", "ksp_rtol": 1e-10, "ksp_max_it": 1000}
#: cells per side of the 3D block of the linear-solve cases (a cube of the Yeoh gel in simple shear)
BOX_CELLS = (12, 20, 28)
for _n in BOX_CELLS:
    for _solver, _options in (("mumps", {}), ("gamg", GAMG)):
        CASES[f"linear_{_solver}_{_n}"] = ("yeoh_shear.toml", {
            "geometry.cells": _n, "loading.steps": 1, "loading.max_shear_strain": 0.1,
            **{f"solver.petsc_options.{k}": v for k, v in _options.items()}})
RUNS = [("delaunay", 1), ("delaunay", 2), ("growth", 1), ("growth", 2)] + [
    (case, 2) for case in CASES if case.startswith("linear")]
EVENTS = ("SNESFunctionEval", "SNESJacobianEval", "SNESSolve", "KSPSolve", "KSPSetUp", "PCSetUp", "PCApply")
NETWORKS, STEPS, RANKS = 1_000_000, 55, (64, 512)
EXCHANGE_BYTES, BANDWIDTH, LATENCY = 792.0, 5e9, 2e-6


# --- measurement (inside mpirun) ----------------------------------------------------------
def measure(case: str, output: Path) -> None:
    from mpi4py import MPI
    from petsc4py import PETSc

    import fenicsfiber.scenes.runner as runner
    from fenicsfiber.scenes import load_scene

    comm = MPI.COMM_WORLD
    scene_file, overrides = CASES[case]
    folder = comm.bcast(tempfile.mkdtemp(prefix="fenicsfiber-scaling-") if comm.rank == 0 else None)
    scene = load_scene(REPO / "demos" / scene_file, {**QUIET, **overrides, "name": f"scaling_{case}",
                                                     "output.directory": folder})
    built = {}
    build_material = runner.build_material

    def keep(scene_, domain, service=None):  # the material the runner builds, to read its counters afterwards
        built["material"], built["domain"] = build_material(scene_, domain, service), domain
        return built["material"]

    runner.build_material = keep
    PETSc.Log.begin()
    start = time.perf_counter()
    if case.startswith("linear"):  # the 3D block in shear: the linear solves alone matter
        runner.run_shear(scene, comm, progress=False)
        metrics = {"cells": built["domain"].topology.index_map(3).size_global, "load_steps": None,
                   "newton_iterations": None, "fa_displacement_mean_um": None}
    else:
        metrics = runner.run_traction(scene, comm, progress=False)
    wall = time.perf_counter() - start
    info = {e: PETSc.Log.Event(e).getPerfInfo() for e in EVENTS}
    domain, material = built["domain"], built["material"]
    record = {"case": case, "ranks": comm.size, "cells": metrics["cells"],
              "dofs": 3 * domain.topology.index_map(0).size_global, "load_steps": metrics["load_steps"],
              "newton_iterations": metrics["newton_iterations"], "wall_time_s": wall,
              "fa_displacement_um": metrics["fa_displacement_mean_um"],
              **{f"{e}_s": comm.allreduce(info[e]["time"], op=MPI.MAX) for e in EVENTS},
              **{f"{e}_count": int(comm.allreduce(info[e]["count"], op=MPI.MAX)) for e in EVENTS}}
    if scene.fibers is not None:
        from dolfinx.mesh import compute_midpoints

        summary = material.solver_summary()
        model = material.model
        state = sum(v.nbytes for v in vars(model).values() if isinstance(v, np.ndarray))
        record.update({key: summary[key] for key in ("network_evaluations", "time_network_kernel_s",
                                                     "time_deformation_gradient_s", "time_stress_update_s",
                                                     "network_kernel_imbalance")})
        record["points"] = comm.allreduce(model.points)
        record["state_bytes_per_point"] = comm.allreduce(state) / record["points"]
        costs = material.point_iterations.reshape(len(material.cells), -1).sum(axis=1)
        centres = compute_midpoints(domain, 3, material.cells)
        gathered = comm.gather((costs, centres), root=0)
        if comm.rank == 0:
            record["cell_costs"] = np.concatenate([g[0] for g in gathered]).tolist()
            record["cell_centres"] = np.concatenate([g[1] for g in gathered]).tolist()
    if comm.rank == 0:
        output.write_text(json.dumps(record) + "\n")


def run_all(runs=RUNS) -> list[dict]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI_", "PMIX_", "HYDRA"))}
    env.setdefault("NUMBA_NUM_THREADS", "1")  # one thread per rank: the model's unit of work
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        for case, ranks in runs:
            out = Path(tmp) / f"{case}_{ranks}.json"
            print(f"measuring {case} on {ranks} rank(s)", flush=True)
            subprocess.run([str(REPO / ".venv" / "bin" / "mpirun"), "-n", str(ranks), sys.executable, __file__,
                            "--measure", case, "--record", str(out)], check=True, env=env, cwd=REPO)
            records.append(json.loads(out.read_text()))
    return records


# --- load imbalance of a cost field ------------------------------------------------------
def bisection_parts(centres: np.ndarray, parts: int) -> list[np.ndarray]:
    """Recursive coordinate bisection into ``parts`` groups of (nearly) equal cell count,
    each cut across the longest extent: compact parts, blind to the cost."""
    def split(index, k):
        if k == 1:
            return [index]
        pts = centres[index]
        axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))
        order = index[np.argsort(pts[:, axis], kind="stable")]
        left = k // 2
        cut = round(len(order) * left / k)
        return split(order[:cut], left) + split(order[cut:], k - left)
    return split(np.arange(len(centres)), parts)


def partition_imbalance(costs: np.ndarray, centres: np.ndarray, parts: int) -> float:
    loads = np.array([costs[p].sum() for p in bisection_parts(centres, parts)])
    return float(loads.max() / loads.mean())


def balanced_imbalance(costs: np.ndarray, parts: int) -> float:
    """Cells dealt longest first to the least loaded rank (LPT)."""
    loads = np.zeros(parts)
    for c in np.sort(costs)[::-1]:
        loads[np.argmin(loads)] += c
    return float(loads.max() / loads.mean())


# --- projection --------------------------------------------------------------------------
def linear_models(records: list[dict]) -> dict:
    by = {r["case"]: r for r in records if r["case"].startswith("linear")}
    m1, m2, g1, g2 = (by[f"linear_{s}_{n}"] for s in ("mumps", "gamg") for n in BOX_CELLS[-2:])
    # PCSetUp is MUMPS's factorisation or GAMG's hierarchy, outside PETSc's KSPSolve event
    per_solve = lambda r: (r["PCSetUp_s"] + r["KSPSolve_s"]) / r["KSPSolve_count"]
    iterations = lambda r: r["PCApply_count"] / r["KSPSolve_count"]
    gamma = math.log(iterations(g2) / iterations(g1)) / math.log(g2["dofs"] / g1["dofs"])
    per_dof_iteration = g2["KSPSolve_s"] / g2["PCApply_count"] / (g2["dofs"] / g2["ranks"])
    setup_per_dof = g2["PCSetUp_s"] / g2["KSPSolve_count"] / (g2["dofs"] / g2["ranks"])
    beta = math.log(per_solve(m2) / per_solve(m1)) / math.log(m2["dofs"] / m1["dofs"])

    def gamg(dofs, ranks):
        its = iterations(g2) * (dofs / g2["dofs"]) ** max(gamma, 0.0)
        return (setup_per_dof + its * per_dof_iteration) * dofs / ranks + its * 6 * LATENCY * math.log2(ranks), its

    def mumps(dofs, ranks):
        return per_solve(m2) * (dofs / m2["dofs"]) ** 2 * m2["ranks"] / ranks

    return {"gamg": gamg, "mumps": mumps, "gamg_iterations_exponent": gamma, "mumps_measured_exponent": beta,
            "gamg_seconds_per_dof_iteration": per_dof_iteration, "gamg_setup_seconds_per_dof": setup_per_dof,
            "gamg_iterations": [iterations(g1), iterations(g2)],
            "seconds_per_solve": {r["case"]: per_solve(r) for r in (m1, m2, g1, g2)}}


def fiber_rates(one: dict, two: dict) -> dict:
    """Seconds per network and evaluation (kernel, rest of the update), per cell and Newton
    iteration (assembly), from the 1-rank run; the 1 → 2 rank speed-ups beside them."""
    E, K = one["network_evaluations"], one["newton_iterations"]
    assembly = one["SNESFunctionEval_s"] - one["time_stress_update_s"] + one["SNESJacobianEval_s"]
    assembly2 = two["SNESFunctionEval_s"] - two["time_stress_update_s"] + two["SNESJacobianEval_s"]
    return {"t_kernel": one["time_network_kernel_s"] / (E * one["points"]),
            "t_update": (one["time_stress_update_s"] - one["time_network_kernel_s"]) / (E * one["points"]),
            "t_assembly": assembly / (K * one["cells"]),
            "evaluations_per_step": E / one["load_steps"], "newton_per_step": K / one["load_steps"],
            "speedup_wall": one["wall_time_s"] / two["wall_time_s"],
            "speedup_kernel": one["time_network_kernel_s"] / two["time_network_kernel_s"],
            "speedup_assembly": assembly / assembly2 if assembly2 > 0 else float("nan"),
            "measured_imbalance_2": two["network_kernel_imbalance"]}


def project(records: list[dict]) -> dict:
    linear = linear_models(records)
    out = {"assumptions": {"networks": NETWORKS, "load_steps": STEPS, "cells": NETWORKS // 8,
                           "dofs": 3 * NETWORKS // 8, "exchange_bytes": EXCHANGE_BYTES, "bandwidth": BANDWIDTH,
                           "allreduce_latency_per_stage_s": LATENCY},
           "linear": {k: v for k, v in linear.items() if not callable(v)}, "models": {}, "rows": []}
    for model in ("delaunay", "growth"):
        one, two = (next(r for r in records if r["case"] == model and r["ranks"] == n) for n in (1, 2))
        rates = fiber_rates(one, two)
        costs, centres = np.array(one["cell_costs"], float), np.array(one["cell_centres"])
        out["models"][model] = {**rates, "state_bytes_per_point": one["state_bytes_per_point"],
                                "measured_points": one["points"]}
        E, K = rates["evaluations_per_step"] * STEPS, rates["newton_per_step"] * STEPS
        for ranks in RANKS:
            n = NETWORKS / ranks
            equivalent = max(2, round(len(costs) * 8 / n))  # parts of n points in the measured gel
            imbalance = {"macro partition": partition_imbalance(costs, centres, min(equivalent, len(costs))),
                         "balanced": balanced_imbalance(costs, min(equivalent, len(costs)))}
            for partition, I in imbalance.items():
                exchange = E * n * EXCHANGE_BYTES / BANDWIDTH if partition == "balanced" else 0.0
                for solver in ("gamg", "mumps"):
                    lin = linear[solver](3 * NETWORKS / 8, ranks)
                    lin = lin[0] if solver == "gamg" else lin
                    parts = {"kernel_s": E * n * rates["t_kernel"] * I, "update_s": E * n * rates["t_update"] + exchange,
                             "assembly_s": K * n / 8 * rates["t_assembly"], "linear_s": K * lin}
                    out["rows"].append({"model": model, "ranks": ranks, "networks_per_rank": n,
                                        "partition": partition, "solver": solver, "imbalance": I, **parts,
                                        "total_h": sum(parts.values()) / 3600,
                                        "state_gb_per_rank": n * one["state_bytes_per_point"] / 1e9})
    return out


def report(records: list[dict], projection: dict) -> None:
    from fenicsfiber.io.tables import format_table

    print("\nmeasured (this machine, NUMBA_NUM_THREADS=1):")
    print(format_table(["case", "ranks", "cells", "dofs", "Newton", "evals", "wall s", "kernel s", "kernel max/mean",
                        "PCSetUp s", "KSPSolve s", "solves", "PCApply"],
                       [[r["case"], r["ranks"], r["cells"], r["dofs"], r["newton_iterations"],
                         r.get("network_evaluations", "-"), r["wall_time_s"], r.get("time_network_kernel_s", "-"),
                         r.get("network_kernel_imbalance", "-"), r.get("PCSetUp_s", "-"), r["KSPSolve_s"],
                         r["KSPSolve_count"], r["PCApply_count"]] for r in records]))
    print("\nrates (1 rank) and the 1 -> 2 rank speed-ups:")
    models = projection["models"]
    print(format_table(["model", "kernel s/net/eval", "update s/net/eval", "assembly s/cell/iter", "evals/step",
                        "Newton/step", "speed-up wall", "kernel", "assembly", "state kB/point"],
                       [[m, v["t_kernel"], v["t_update"], v["t_assembly"], v["evaluations_per_step"],
                         v["newton_per_step"], v["speedup_wall"], v["speedup_kernel"], v["speedup_assembly"],
                         v["state_bytes_per_point"] / 1e3] for m, v in models.items()]))
    lin = projection["linear"]
    print(f"\nGAMG: {lin['gamg_iterations'][0]:.0f} -> {lin['gamg_iterations'][1]:.0f} iterations per solve "
          f"(exponent {lin['gamg_iterations_exponent']:.2f} in dofs), {lin['gamg_seconds_per_dof_iteration']:.2e} s per "
          f"dof and iteration, setup {lin['gamg_setup_seconds_per_dof']:.2e} s per dof; MUMPS measured exponent "
          f"{lin['mumps_measured_exponent']:.2f} (projected with 2); seconds per solve (setup + solve): "
          + ", ".join(f"{k} {v:.3g}" for k, v in lin["seconds_per_solve"].items()))
    a = projection["assumptions"]
    print(f"\nprojection: 3D gel, {a['networks']:.0e} networks ({a['cells']} cells, {a['dofs']} dofs), "
          f"{a['load_steps']} load steps:")
    print(format_table(["model", "ranks", "networks/rank", "partition", "solver", "imbalance", "kernel h", "update h",
                        "assembly h", "linear h", "total h", "state GB/rank"],
                       [[r["model"], r["ranks"], r["networks_per_rank"], r["partition"], r["solver"], r["imbalance"],
                         r["kernel_s"] / 3600, r["update_s"] / 3600, r["assembly_s"] / 3600, r["linear_s"] / 3600,
                         r["total_h"], r["state_gb_per_rank"]] for r in projection["rows"]]))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--measure", choices=sorted(CASES), help=argparse.SUPPRESS)
    parser.add_argument("--record", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--project", action="store_true", help="project from the saved measurements only")
    parser.add_argument("--remeasure", nargs="+", metavar="PREFIX",
                        help="measure only the cases starting with these, keeping the other saved records")
    parser.add_argument("--output", type=Path, default=OUTPUT)
    args = parser.parse_args()
    if args.measure:
        import mpi4py.MPI  # noqa: F401  (before dolfinx)

        return measure(args.measure, args.record)
    if args.project or args.remeasure:
        records = json.loads(args.output.read_text())["records"]
        if args.remeasure:
            redo = [(c, n) for c, n in RUNS if c.startswith(tuple(args.remeasure))]
            keep = [r for r in records if (r["case"], r["ranks"]) not in redo and (r["case"], r["ranks"]) in RUNS]
            records = keep + run_all(redo)
    else:
        records = run_all()
    projection = project(records)
    args.output.write_text(json.dumps({"records": records, "projection": projection}, indent=1) + "\n")
    report(records, projection)
    print(f"\nwrote {args.output}")


if __name__ == "__main__":
    main()
