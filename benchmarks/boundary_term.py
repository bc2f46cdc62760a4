"""The boundary term of volume averaging (the paper's equation (5), docs/model.md §3):
what it changes in the traction comparison, what it costs, and how it scales with the RVE.

    NUMBA_NUM_THREADS=1 .venv/bin/mpirun -n 2 .venv/bin/python benchmarks/boundary_term.py \
        [--part comparison|rve|all] [--models growth delaunay] [--thickness 10 30 50 200]

- comparison: both fiber demos at each thickness under the default preset, the term off
  then on, one right after the other (the wall-time ratio is side by side): ū_FA, σ1_FA
  (nodal), the |u| ≥ 0.9 µm depth, Δα, Newton and network iterations, ‖Q‖/‖div σ‖ over the
  FA cells, each beside the paper's Table 2, and the growth/Delaunay ratio of ū_FA.
- cost: the term's own cost, apart from the Newton paths it changes (``cost``), serial;
- element_field: the next candidate's size (``element_field``), serial;
- rve: the term on at h = 10 µm with the fiber radius ×0.5, ×1 and ×2 (the RVE side
  a = sqrt(L̂ A_f / φ) ×0.5 / ×2), Ef·Af refitted to the shear target each time
  (``fenicsfiber.scenes.fit``, 3 library draws), as the paper fitted: with the term, a
  enters the balance (Q ∝ 1/a at a fitted stress).

Writes benchmarks/boundary_term.json (a part's rows replace that part's; the others are
kept) and prints the tables.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mpi4py import MPI

from fenicsfiber.analysis.boundary_term import STUDY_COLUMNS, study_row, study_saturation, study_table
from fenicsfiber.io.tables import format_table
from fenicsfiber.scenes import load_scene
from fenicsfiber.scenes.fit import fit_fiber_stiffness
from fenicsfiber.scenes.runner import run_traction

REPO = Path(__file__).resolve().parents[1]
WORK = Path("/tmp/fenicsfiber-benchmark/boundary_term")
OUT = REPO / "benchmarks" / "boundary_term.json"
QUIET = {"output.xdmf": False, "output.pictures": False, "output.checkpoint_every": 0,
         "output.directory": str(WORK)}
RADII = (0.025, 0.05, 0.1)  # µm: the demos' 0.05 ×0.5, ×1, ×2


def run(model: str, thickness: float, term: bool, name: str, comm, **overrides) -> dict:
    scene = load_scene(REPO / "demos" / f"{model}_traction.toml",
                       {**QUIET, "geometry.thickness": thickness, "network.boundary_term": term, "name": name,
                        **overrides})
    return study_row(model, thickness, term, run_traction(scene, comm, progress=False))


def comparison(models, thicknesses, comm) -> list[dict]:
    rows = []
    for model in models:
        for h in thicknesses:
            for term in (False, True):
                rows.append(run(model, h, term, f"bt_{model}_{'on' if term else 'off'}", comm))
                if comm.rank == 0:
                    print(f"  {model} h={h:g} term {'on' if term else 'off'}: u_FA {rows[-1]['u_fa_um']:.4f} um, "
                          f"{rows[-1]['wall_s']:.0f} s", flush=True)
    return rows


def rve(models, comm) -> list[dict]:
    rows = []
    for model in models:
        for radius in RADII:
            shear = load_scene(REPO / "demos" / f"{model}_shear.toml", {**QUIET, "fibers.fiber_radius": radius})
            EfAf = fit_fiber_stiffness(shear, 3, comm)["EfAf_nN"]
            row = run(model, 10.0, True, f"rve_{model}_{radius:g}", comm, **{"fibers.fiber_radius": radius,
                                                                          "fibers.EfAf": EfAf})
            rows.append({**row, "fiber_radius_um": radius, "EfAf_nN": EfAf})
            if comm.rank == 0:
                print(f"  {model} radius {radius:g}: Ef·Af {EfAf:.4g} nN, u_FA {row['u_fa_um']:.4f} um, "
                      f"Q/div σ {row['q_ratio_mean']:.3g}", flush=True)
    return rows


def cost(comm, repeats: int = 3) -> list[dict]:
    """The term's own cost, apart from the Newton paths it changes: (1) the network solves of
    one load step's F at 400 Gauss points of each fiber model, with and without the face
    forces and Q, alternating; (2) one residual and Jacobian assembly of the h = 10 µm
    Delaunay gel with and without the term's forms (the networks evaluated once, outside)."""
    import numpy as np
    from dolfinx.fem import petsc as fem_petsc

    from fenicsfiber.networks.model import NetworkModel, SolverOptions
    from fenicsfiber.scenes.fiber_model import cached_library, network_material
    from fenicsfiber.mesh.gel import build_gel_mesh
    from fenicsfiber.problem import HyperelasticProblem
    from fenicsfiber.problem.loads import gel_traction

    rows = []
    rng = np.random.default_rng(0)
    F = np.eye(3) + 0.15 * rng.standard_normal((400, 3, 3)) / 3
    for model in ("delaunay", "growth"):
        scene = load_scene(REPO / "demos" / f"{model}_traction.toml", QUIET)
        library = cached_library(model, scene.network, comm)
        options = SolverOptions(**scene.network.solver)
        times = {False: [], True: []}
        for _ in range(repeats):
            for term in (False, True):
                solver = NetworkModel(library, scene.fibers, np.arange(400) % len(library.networks), options, term)
                started = time.perf_counter()
                solver.solve(F, tangent=True, raise_on_failure=False)
                times[term].append(time.perf_counter() - started)
        rows.append({"part": f"{model}: 400 network solves with the tangent", "off_s": min(times[False]),
                     "on_s": min(times[True])})
    scene = load_scene(REPO / "demos" / "delaunay_traction.toml", QUIET)
    gel = build_gel_mesh(scene.geometry, comm)
    times = {}
    for term in (False, True):
        material = network_material(load_scene(REPO / "demos" / "delaunay_traction.toml",
                                               {**QUIET, "network.boundary_term": term}), gel.mesh)
        problem = HyperelasticProblem(gel.mesh, material, *gel_traction(gel, scene.loading.total_force))
        problem.u.interpolate(lambda X: np.vstack([-0.02 * X[1], 0.01 * X[0], 0 * X[0]]))
        material.update()
        best = np.inf
        for _ in range(repeats):
            started = time.perf_counter()
            problem.internal_force()
            A = fem_petsc.assemble_matrix(problem.jacobian_form)
            A.assemble()
            best = min(best, time.perf_counter() - started)
        times[term] = best
        problem.destroy()
    rows.append({"part": "residual + Jacobian assembly, Delaunay gel h = 10 µm", "off_s": times[False],
                 "on_s": times[True]})
    return rows


def element_field(comm) -> list[dict]:
    """The next candidate, estimated: the lineage's codes evaluate u_k,j in Q from the
    element's displacement field over the RVE instead of the RVE's affine boundary. With
    their boundary sum s_ij dS = f_i n_j, a network whose boundary forces are the averaged
    stress's (s = σ) then keeps Q_i = Σ_m σ_im ∂_m u_m,m − σ_ij ∂_j(div u) (docs/model.md
    §3), a systematic body force where ours has a random one. Its size against div σ over
    the FA cells' Gauss points, from each fiber demo at h = 10 µm (term on, default preset),
    the stress and u of the converged state (nodal stress field, as div σ's)."""
    import basix
    import numpy as np
    import ufl
    from dolfinx import fem

    from fenicsfiber import jit
    from fenicsfiber.analysis.boundary_term import stress_divergence
    from fenicsfiber.analysis.stress import StressSampler
    from fenicsfiber.analysis.traction import fa_cells
    from fenicsfiber.mesh.gel import build_gel_mesh
    from fenicsfiber.problem import HyperelasticProblem, solve_load_path
    from fenicsfiber.problem.hyperelastic import FULL_DEGREE
    from fenicsfiber.problem.loads import gel_traction
    from fenicsfiber.scenes.runner import build_material

    rows = []
    for model in ("delaunay", "growth"):
        scene = load_scene(REPO / "demos" / f"{model}_traction.toml", QUIET)
        gel = build_gel_mesh(scene.geometry, comm)
        problem = HyperelasticProblem(gel.mesh, build_material(scene, gel.mesh), *gel_traction(
            gel, scene.loading.total_force), scene.solver)
        solve_load_path(problem, scene.loading.steps, scene.loading.max_cutbacks)
        sampler = StressSampler(problem)
        nodal = sampler.nodal(sampler.gauss())
        sigma = fem.Function(fem.functionspace(gel.mesh, ("Lagrange", 1, (3, 3))))
        sigma.x.array[:] = nodal.reshape(-1)
        u = problem.u
        Finv = ufl.inv(ufl.Identity(3) + ufl.grad(u))
        h = ufl.grad(u) * Finv  # ∂u_k/∂x_j
        i, j, k, m = ufl.indices(4)
        dh = ufl.as_tensor(ufl.grad(h)[k, j, m] * Finv[m, i], (k, j, i))  # ∂h_kj/∂x_i (within a cell)
        grad_div = ufl.as_vector(dh[k, k, j], j)
        normal = ufl.as_vector([sum(sigma[i, mm] * dh[mm, mm, mm] for mm in range(3)) for i in range(3)])
        q = normal - ufl.as_vector(sigma[i, j] * grad_div[j], i)
        points, _ = basix.make_quadrature(basix.CellType.hexahedron, FULL_DEGREE)
        cells = fa_cells(gel)
        q_fa = np.linalg.norm(jit.expression(q, points).eval(gel.mesh, cells).reshape(-1, 3), axis=1)
        d_fa = np.linalg.norm(stress_divergence(problem, nodal, cells).reshape(-1, 3), axis=1)
        ours = problem.material.boundary_term_gauss()
        ours_fa = np.linalg.norm(ours.reshape(-1, 8, 3)[cells].reshape(-1, 3), axis=1)
        rows.append({"model": model, "element_field_ratio_mean": float(np.mean(q_fa / d_fa)),
                     "element_field_ratio_max": float(np.max(q_fa / d_fa)),
                     "element_field_mean_kPa_per_um": float(q_fa.mean()),
                     "ours_ratio_mean": float(np.mean(ours_fa / d_fa)), "div_sigma_mean_kPa_per_um": float(d_fa.mean())})
        problem.destroy()
        if comm.rank == 0:
            print(f"  {model}: element-field Q / div σ {rows[-1]['element_field_ratio_mean']:.3g} (mean), "
                  f"ours {rows[-1]['ours_ratio_mean']:.3g}", flush=True)
    return rows


def print_tables(data: dict) -> None:
    if data.get("comparison"):
        print(format_table(STUDY_COLUMNS, study_table(data["comparison"])))
        print(format_table(["model", "term", "u_inf µm", "paper", "h_crit µm", "paper"],
                           study_saturation(data["comparison"])))
    if data.get("cost"):
        print(format_table(["part", "term off s", "term on s", "on / off"],
                           [[r["part"], r["off_s"], r["on_s"], r["on_s"] / r["off_s"]] for r in data["cost"]]))
    if data.get("element_field"):
        print(format_table(["model", "element-field Q/div σ mean", "max", "ours mean"],
                           [[r["model"], r["element_field_ratio_mean"], r["element_field_ratio_max"],
                             r["ours_ratio_mean"]] for r in data["element_field"]]))
    rows = data.get("rve", [])
    if rows:
        print(format_table(["model", "r_f µm", "Ef·Af nN", "ū_FA µm", "σ1_FA Pa", "Q/divσ mean", "max",
                            "‖Q‖ kPa/µm"],
                           [[r["model"], r["fiber_radius_um"], r["EfAf_nN"], r["u_fa_um"], r["s1_fa_Pa"],
                             r["q_ratio_mean"], r["q_ratio_max"], r["q_mean_kPa_per_um"]] for r in rows]))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["comparison", "rve", "cost", "element_field", "all"], default="all")
    parser.add_argument("--models", nargs="+", choices=["growth", "delaunay"], default=["delaunay", "growth"])
    parser.add_argument("--thickness", nargs="+", type=float, default=[10.0, 30.0, 50.0, 200.0])
    parser.add_argument("--table", action="store_true", help="print the saved tables and run nothing")
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    if not args.table:
        started = time.perf_counter()
        if args.part in ("comparison", "all"):
            data["comparison"] = comparison(args.models, args.thickness, comm)
        if args.part in ("rve", "all"):
            data["rve"] = rve(args.models, comm)
        if args.part in ("cost", "all"):
            data["cost"] = cost(comm)
        if args.part in ("element_field", "all"):
            data["element_field"] = element_field(comm)
        data.update({"preset": "default", "ranks": comm.size, "wall_s": time.perf_counter() - started})
        if comm.rank == 0:
            OUT.write_text(json.dumps(data, indent=1) + "\n")
            print(f"wrote {OUT}")
    if comm.rank == 0:
        print_tables(data)


if __name__ == "__main__":
    main()
