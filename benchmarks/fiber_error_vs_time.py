"""Fiber-model traction runs: error against wall time for each accuracy knob, with the
statistical floor of the network draw.

One knob at a time is moved from the paper's settings (``preset = "paper"``, or with
``--preset default`` from the default preset's, which makes growth affordable): load steps, FA
element size, mesh layout, library size, network-solver tolerance, macro (SNES) tolerance and
where a step's network solves start (for growth also the secant start).  The
error of each metric — FA displacement ū_FA, FA σ1 (nodal), Δα over the top block and
the |u| ≥ 0.9 µm depth — is taken against that knob's tightest value (the other knobs
at the scene's settings), so each curve shows what that knob alone costs.  The floor:
the same metrics over three placement seeds and three library seeds at the scene's
settings; an error below their spread (SD) is not worth paying for, and the table
marks it.

    NUMBA_NUM_THREADS=1 .venv/bin/mpirun -n 2 .venv/bin/python benchmarks/fiber_error_vs_time.py \\
        --model delaunay --thickness 10 [--knobs steps mesh] [--preset default] [--quick]

Runs are saved under --work (default /tmp/fenicsfiber-benchmark) in folders named by
their physics fingerprint, so a killed study reruns only what is missing and the same
physics under two knobs (library 50, seeds' default, steps 55) runs once.  A setting
that fails is recorded as failed; each knob's reference is its tightest converged value.  Writes
benchmarks/fiber_error_vs_time_<model>_h<h>[_default].json and .png.  ``--quick`` is a smoke
version (coarse mesh, few networks) for checking the script, not for its numbers.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fenicsfiber.errors import ConvergenceError
from fenicsfiber.io.tables import format_table
from fenicsfiber.scenes.schema import PRESETS
from traction_metrics import METRICS, relative_difference, saved_or_run_by_physics

REPO = Path(__file__).resolve().parents[1]


def knobs(model: str) -> dict:
    """knob -> (list of (label, overrides)), the last one the knob's tightest value."""
    network_tolerance = [(f"{t:g}", {"network.solver.rtol": t, "network.solver.atol": t}) for t in (1e-6, 1e-7)]
    network_tolerance.append(("1e-10", {"network.solver.rtol": 1e-10, "network.solver.atol": 1e-10,
                                        **({"network.solver.stress_rtol": 1e-8} if model == "growth" else {})}))
    # growth networks converge on their stress (their force residual creeps along
    # near-mechanisms): stress_rtol decides their cost; the paper preset's is 1e-6
    stress_tolerance = [(f"{t:g}", {"network.solver.stress_rtol": t}) for t in (1e-3, 1e-4, 1e-5, 1e-6, 1e-8)]
    return {
        "steps": [(str(n), {"loading.steps": n}) for n in (1, 2, 5, 11, 55)],
        **({"stress_tol": stress_tolerance} if model == "growth" else {}),
        # the FA band (6 µm) stays an integer number of elements: 4, 6, 10, 15
        "mesh": [(f"{s:g}", {"geometry.fine_size": s}) for s in (1.5, 1.0, 0.6, 0.4)],
        # the far field: unstructured quads graded away from the refined patch, against the
        # tensor product whose refined columns and rows run through the whole block; networks
        # placed by position, so both hold the same ones in their common refined patch
        "layout": [(name, {"geometry.layout": name, "network.placement": "position"}) for name in ("local", "tensor")],
        "library": [(str(n), {"network.count": n}) for n in (10, 25, 50, 100)],
        "network_tol": network_tolerance,
        "macro_tol": [(f"{t:g}", {"solver.petsc_options.snes_rtol": t}) for t in (1e-3, 1e-4, 1e-6, 1e-8, 1e-10)],
        # the skip-solve shortcut (network.solver.skip_tol; 0 = off, the reference): exact
        # to the Newton tolerance by construction (the exact pass), so this measures its cost
        "skip_tol": [(f"{t:g}", {"network.solver.skip_tol": t}) for t in (3e-2, 1e-2, 1e-3, 0.0)],
        # where a step's network solves start (network.solver.start): its second or first
        # iterate's equilibrium against the committed state (the reference: every earlier run's rule)
        "start": [("second_iterate", {"network.solver.start": "second_iterate"}),
                  ("first_iterate", {"network.solver.start": "first_iterate"}),
                  ("committed", {"network.solver.start": "committed"})],
        # a step's first network solves along each network's last step (network.solver.secant;
        # growth only: it needs predictor = false) against the affine start
        **({"secant": [("on", {"network.solver.secant": True}), ("off", {"network.solver.secant": False})]}
           if model == "growth" else {}),
        # the knobs combined: the default preset's steps and macro tolerance against the paper's
        "preset": [("default", {"preset": "default"}), ("paper", {"preset": "paper"})],
    }


SEEDS = [("placement", {"network.placement_seed": s}) for s in (1, 2)] + \
        [("library", {"network.seed": s}) for s in (2017, 2018)]

QUICK = {"geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "network.count": 6, "loading.steps": 3}


def run(model, thickness, name, overrides, work, quick, comm, preset="paper"):
    scene_file = REPO / "demos" / f"{model}_traction.toml"
    base = {"preset": preset, "geometry.thickness": thickness, "output.xdmf": False, "output.pictures": False,
            "output.checkpoint_every": 0, "output.directory": str(work), **(QUICK if quick else {})}
    # the same run under two names (the library knob's 50, the seeds' default, the steps
    # knob's 55) is run once
    try:
        m = saved_or_run_by_physics(scene_file, model, {**base, **overrides}, comm)
    except ConvergenceError as err:  # a setting that fails is a result too
        if comm.rank == 0:
            print(f"  {name:24s} failed: {str(err)[:160]}", flush=True)
        return {"case": name, "overrides": overrides, "failed": str(err), "wall_time_s": None,
                "newton_iterations": None, **{short: None for short in METRICS}}
    record = {"case": name, "overrides": overrides, "wall_time_s": m["wall_time_s"], "cells": m["cells"],
              "newton_iterations": m["newton_iterations"], "load_steps": m["load_steps"],
              "network_evaluations": m.get("network_evaluations"),
              "network_iterations": m.get("network_iterations"),
              "kernel_imbalance": m.get("network_kernel_imbalance")}
    record.update({short: m.get(key) for short, key in METRICS.items()})
    if comm.rank == 0:
        print(f"  {name:24s} {m['wall_time_s']:8.1f} s  u_FA {m['fa_displacement_mean_um']:.6g}", flush=True)
    return record


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", choices=["delaunay", "growth"], default="delaunay")
    parser.add_argument("--thickness", type=float, default=10.0)
    parser.add_argument("--knobs", nargs="+", default=None, help="default: all, then the seeds")
    parser.add_argument("--values", nargs="+", default=None,
                        help="only these values (labels, e.g. --knobs steps --values 1 5 55); the last is the reference")
    parser.add_argument("--no-seeds", action="store_true", help="skip the statistical floor")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="paper",
                        help="the settings each knob is moved from")
    parser.add_argument("--quick", action="store_true", help="coarse smoke version (numbers not meaningful)")
    parser.add_argument("--work", default="/tmp/fenicsfiber-benchmark")
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    tag = (f"{args.model}_h{args.thickness:g}" + ("" if args.preset == "paper" else f"_{args.preset}")
           + ("_quick" if args.quick else ""))
    work = Path(args.work) / tag
    out = REPO / "benchmarks" / f"fiber_error_vs_time_{tag}.json"
    study = {"model": args.model, "thickness_um": args.thickness, "ranks": comm.size, "quick": args.quick,
             "preset": args.preset,
             "knobs": {}, "seeds": []}
    chosen = knobs(args.model)
    for knob in args.knobs or list(chosen):
        if comm.rank == 0:
            print(f"{knob}:", flush=True)
        values = [v for v in chosen[knob] if args.values is None or v[0] in args.values]
        if args.quick and knob == "mesh":
            values = [(label, {**o, "geometry.coarse_size": 8.0}) for label, o in values]
        records = [run(args.model, args.thickness, f"{knob}_{label}", o, work, args.quick, comm, args.preset)
                   for label, o in values]
        reference = next(r for r in reversed(records) if "failed" not in r)  # the tightest that converged
        for r in records:
            r.update({f"error_{k}": relative_difference(r[k], reference[k]) for k in METRICS})
            r["reference"] = reference["case"]
        study["knobs"][knob] = records
        _write(study, out, comm)
    if not args.no_seeds:
        if comm.rank == 0:
            print("seeds:", flush=True)
        drawn = run(args.model, args.thickness, "seed_default", {}, work, args.quick, comm, args.preset)
        study["seeds"] = [drawn] + [run(args.model, args.thickness, f"seed_{kind}_{list(o.values())[0]}", o, work,
                                        args.quick, comm, args.preset) for kind, o in SEEDS]
        values = {k: np.array([r[k] for r in study["seeds"] if r[k] is not None]) for k in METRICS}
        study["floor"] = {k: float(v.std(ddof=1) / abs(v.mean())) if len(v) > 1 and v.mean() else None
                          for k, v in values.items()}
    _write(study, out, comm)
    if comm.rank == 0:
        print(table(study))
        picture(study, out.with_suffix(".png"))
        print(f"wrote {out} and {out.with_suffix('.png')}")


def _write(study, out, comm):
    if comm.rank == 0:
        out.write_text(json.dumps(study, indent=2) + "\n")


def table(study) -> str:
    floor = study.get("floor", {})
    rows = []
    for knob, records in study["knobs"].items():
        for r in records:
            errors = []
            for k in METRICS:
                e = r[f"error_{k}"]
                below = floor.get(k) is not None and e is not None and e < floor[k]
                errors.append(None if e is None else f"{e:.2e}" + ("*" if below else ""))
            value = r["case"][len(knob) + 1:] + (" (failed)" if "failed" in r else "")
            rows.append([knob, value, r["wall_time_s"], r["newton_iterations"], *errors])
    text = format_table(["knob", "value", "time s", "Newton", *(f"err {k}" for k in METRICS)], rows)
    if floor:
        text += "\nstatistical floor (SD/mean over 3 placement and 3 library seeds): " + ", ".join(
            f"{k} {v:.2e}" for k, v in floor.items() if v is not None) + "   (* below the floor)"
    return text


def picture(study, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, metric in zip(axes, ("u_FA", "s1_FA")):
        for knob, records in study["knobs"].items():
            pts = [(r["wall_time_s"], r[f"error_{metric}"]) for r in records if r[f"error_{metric}"]]
            if pts:
                ax.loglog(*zip(*pts), "o-", label=knob)
        if study.get("floor", {}).get(metric):
            ax.axhline(study["floor"][metric], color="grey", ls="--", label="seed spread (SD)")
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel(f"relative error of {metric}")
        ax.set_title(f"{study['model']}, h = {study['thickness_um']:g} µm, from the "
                     f"{study.get('preset', 'paper')} preset, {study['ranks']} rank(s)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
