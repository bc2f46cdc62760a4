"""How much the FA displacement at h = 10 µm moves with each modelling choice the paper
leaves open, one at a time (issue 14 §2), for one fiber model.

    NUMBA_NUM_THREADS=1 .venv/bin/mpirun -n 2 .venv/bin/python benchmarks/modelling_choices.py \
        [--model delaunay|growth] [--steps 11] [--fine-size 0.6] [--coarse-size 4]

Each choice that changes the networks or the fit refits Ef·Af to the shear target first
(``fenicsfiber.scenes.fit``, 3 library draws, the model's shear scene with the same
changes), as the paper did; the baseline is refitted the same way, so every row differs
from it by the choice alone. Choices:
- fit: relative misfit over γ = 0.1–0.5 (baseline), absolute misfit, only γ ≤ 0.3, only γ ≤ 0.2,
  only γ ≥ 0.4;
- the matrix term's volumetric rule: full (baseline, the networks' 8 points) or reduced;
- Delaunay only: seeds outside the cube as boundary nodes (baseline) or fibers clipped at the faces;
- the traction library's seed (+1, +2; no refit: the statistical spread) and size (100 networks);
- the RVE's physical size: fiber radius ×2 (side a ×2 at the same volume fraction);
- the boundary term of volume averaging (the paper's equation (5), docs/model.md §3) on, and
  on with the RVE side ×2 (with the term, the RVE size enters the balance).
The baseline is the default: div σ = 0.  Also the displacement gradient ‖∇u‖ over the FA cells
(mean) and the gel (max), read off the baseline's saved maps, and the measured size of the
term, ‖Q‖/‖div σ‖ over the FA cells, from the run with it.

Writes benchmarks/modelling_choices_<model>.json (the report's --choices input) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fenicsfiber.errors import ConvergenceError
from fenicsfiber.io.tables import format_table
from fenicsfiber.scenes import load_scene
from fenicsfiber.scenes.fit import fit_fiber_stiffness
from fenicsfiber.scenes.runner import run_traction

REPO = Path(__file__).resolve().parents[1]
WORK = Path("/tmp/fenicsfiber-benchmark/choices")
QUIET = {"output.xdmf": False, "output.pictures": False, "output.checkpoint_every": 0,
         "output.directory": str(WORK)}


def choices(model: str) -> list[tuple[str, dict, dict, dict | None]]:
    """(choice, overrides of both scenes, of the traction scene only, fit options or None: no refit)."""
    rows = [("baseline (relative fit, γ 0.1-0.5; matrix full; library 50; div σ = 0)", {}, {}, {}),
            ("fit: absolute misfit", {}, {}, {"weighting": "absolute"}),
            ("fit: only γ <= 0.3", {}, {}, {"max_strain": 0.3}),
            ("fit: only γ <= 0.2", {}, {}, {"max_strain": 0.2}),
            # the FA's strains (‖∇u‖ 0.6 there) are the curve's large ones
            ("fit: only γ >= 0.4", {}, {}, {"min_strain": 0.4}),
            ("matrix term: reduced volumetric rule", {}, {"solver.volumetric_integration": "reduced"}, {}),
            ("traction library seed +1", {}, {"network.seed": 2017}, None),
            ("traction library seed +2", {}, {"network.seed": 2018}, None),
            ("traction library: 100 networks", {}, {"network.count": 100}, None),
            ("RVE side x2 (fiber radius x2)", {"fibers.fiber_radius": 0.1}, {}, {}),
            # the paper's equation (5) in full (docs/model.md §3): the shear fit does not see
            # the term (homogeneous shear), the traction does; with it the RVE size enters
            ("boundary term of eq. (5) on", {}, {"network.boundary_term": True}, {}),
            ("boundary term on, RVE side x2", {"fibers.fiber_radius": 0.1}, {"network.boundary_term": True}, {})]
    if model == "delaunay":
        rows.insert(5, ("Delaunay boundary: fibers clipped at the faces", {"network.generator": {"boundary": "clip"}},
                        {}, {}))
    return rows


def displacement_gradient(maps) -> np.ndarray:
    """‖∇u‖ (Frobenius) per cell: the affine least-squares fit of the corner displacements."""
    X, u = maps["corners"], maps["corner_u"]
    Xc = X - X.mean(axis=1, keepdims=True)
    A = np.concatenate([np.ones(X.shape[:2] + (1,)), Xc], axis=2)
    G = np.stack([np.linalg.lstsq(a, b, rcond=None)[0][1:] for a, b in zip(A, u)])
    return np.linalg.norm(G, axis=(1, 2))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", choices=["delaunay", "growth"], default="delaunay")
    parser.add_argument("--steps", type=int, default=11, help="load steps (11 = 55 to 4e-12 for Delaunay)")
    parser.add_argument("--fine-size", type=float, default=0.6)
    parser.add_argument("--coarse-size", type=float, default=4.0)
    parser.add_argument("--draws", type=int, default=3)
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    # the baseline solves div σ = 0 (the paper preset's boundary term off): the term is a row
    mesh = {"preset": "paper", "geometry.fine_size": args.fine_size, "geometry.coarse_size": args.coarse_size,
            "loading.steps": args.steps, "geometry.thickness": 10.0, "network.boundary_term": False}
    rows, fitted = [], {}
    for choice, both, traction_only, fit in choices(args.model):
        start = time.perf_counter()
        if fit is not None:
            key = json.dumps([both, fit], sort_keys=True)
            if key not in fitted:
                shear = load_scene(REPO / "demos" / f"{args.model}_shear.toml", {**QUIET, **both})
                fitted[key] = fit_fiber_stiffness(shear, args.draws, comm, **fit)["EfAf_nN"]
            EfAf = fitted[key]
        else:
            EfAf = rows[0]["EfAf_nN"]
        name = f"choice{len(rows)}_{args.model}"
        scene = load_scene(REPO / "demos" / f"{args.model}_traction.toml",
                           {**QUIET, **mesh, **both, **traction_only, "fibers.EfAf": EfAf, "name": name})
        try:
            m = run_traction(scene, comm, progress=False)
        except ConvergenceError as err:  # recorded, not fatal: the other choices still run
            rows.append({"choice": choice, "EfAf_nN": EfAf, "failed": str(err), "wall_s": time.perf_counter() - start})
            continue
        rows.append({"choice": choice, "EfAf_nN": EfAf, "u_fa_um": m["fa_displacement_mean_um"],
                     "s1_fa_Pa": m["fa_principal_stress_nodal_mean_Pa"], "wall_s": time.perf_counter() - start,
                     "folder": str(WORK / f"{name}_h10"),
                     **{key: m[key] for key in ("boundary_term_ratio_fa_mean", "boundary_term_ratio_fa_max")
                        if key in m}})
        if comm.rank == 0:
            print(f"  {choice}: Ef·Af {EfAf:.4g} nN, u_FA {rows[-1]['u_fa_um']:.4f} um", flush=True)
    if comm.rank != 0:
        return
    base = rows[0]
    for r in rows:
        r["u_fa_change"] = r["u_fa_um"] / base["u_fa_um"] - 1.0 if "u_fa_um" in r else None
    maps = np.load(Path(base["folder"]) / "maps.npz")
    grad = displacement_gradient(maps)
    X = maps["corners"]
    top = np.isclose(X[:, :, 1].max(axis=1), 10.0) & (X[:, :, 0].max(axis=1) > 9.0) & (X[:, :, 0].min(axis=1) < 15.0)
    estimate = {"grad_u_fa_mean": float(grad[top].mean()), "grad_u_max": float(grad.max())}
    measured = [r for r in rows if "boundary_term_ratio_fa_mean" in r]
    if measured:  # the term itself, from the first run with it
        estimate.update(q_ratio_fa_mean=measured[0]["boundary_term_ratio_fa_mean"],
                        q_ratio_fa_max=measured[0]["boundary_term_ratio_fa_max"])
    print(format_table(["choice", "Ef·Af nN", "u_FA um", "change", "s1_FA Pa", "wall s"],
                       [[r["choice"], r["EfAf_nN"], r.get("u_fa_um", "failed"), r["u_fa_change"], r.get("s1_fa_Pa"),
                         r["wall_s"]] for r in rows]))
    print(f"‖∇u‖: {estimate['grad_u_fa_mean']:.3f} over the FA cells (mean), {estimate['grad_u_max']:.3f} at most")
    if "q_ratio_fa_mean" in estimate:
        print(f"‖Q‖/‖div σ‖ over the FA cells with the term: {estimate['q_ratio_fa_mean']:.3g} (mean), "
              f"{estimate['q_ratio_fa_max']:.3g} at most")
    out = REPO / "benchmarks" / f"modelling_choices_{args.model}.json"
    out.write_text(json.dumps({"model": args.model, "thickness_um": 10.0, "mesh": mesh, "ranks": comm.size,
                               "rows": rows, "boundary_correction_estimate": estimate}, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
