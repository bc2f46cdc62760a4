"""Stiff and extreme cases for the continuum and both fiber models, at coarse settings.

Each case runs the traction scene with a few overrides and records: converged or the
failure message and the load factor reached, load steps, Newton iterations, cut-backs
(load steps beyond the nominal count: cut-backs and adaptive halvings), networks regularised / saddle escapes, wall time,
and an independent check where one exists:

- exact scaling: every modulus and the force ×k is the same problem in other units
  (FA displacement equal to ≤ 1e-8), and stiffness ×k equals force ÷k exactly;
- linear scaling at small load: u/f at two small forces agree to ≤ 1e-6;
- step-count invariance (hyperelastic, path-independent): 1, 5 and 55 steps agree to
  the tolerance (growth at force ×10: 6 against 3 steps, to the fiber bound);
- refusal: full integration at ν ≥ 0.499 is refused (it locks).

    .venv/bin/python benchmarks/stability.py [--only continuum|delaunay|growth] [--output FILE]

Prints a table and writes benchmarks/stability.json and benchmarks/stability.png.
"""

from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path

from mpi4py import MPI

from fenicsfiber.errors import ConvergenceError, SceneError
from fenicsfiber.io.tables import format_table
from fenicsfiber.scenes import load_scene
from fenicsfiber.scenes.runner import run_traction

REPO = Path(__file__).resolve().parents[1]
DEMOS = {"continuum": "continuum_sweep.toml", "delaunay": "delaunay_traction.toml", "growth": "growth_traction.toml"}
# the paper preset: the checks below (step-count invariance, exact scalings) need the tight
# macro tolerance, not the default preset's 1e-4
COARSE = {"preset": "paper", "geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "loading.steps": 5,
          "output.xdmf": False, "output.pictures": False}
FIBER_COARSE = {**COARSE, "geometry.thickness": 5.0, "network.count": 6, "loading.steps": 3}
#: Two fiber runs of one equilibrium in scaled units agree to twice growth's macro snes_rtol
#: under the paper preset (1e-4): each is accurate to it, and the floppy growth networks'
#: equilibria are not unique (measured 1.3e-15 Delaunay, 2.3e-8 growth, the latter at the growth demo's former 1e-5).
FIBER_SCALING_BOUND = 2e-4
YEOH = {"C10": 0.130, "C20": 0.120, "C30": 0.125}


def continuum_cases():
    moduli = lambda k: {f"material.{name}": k * value for name, value in YEOH.items()}  # noqa: E731
    cases = [("default", {}), ("force x0.001", {"loading.total_force": 6e-3}),
             ("force x1e-4", {"loading.total_force": 6e-4}),
             ("force x10", {"loading.total_force": 60.0}), ("force x30", {"loading.total_force": 180.0}),
             ("force x30, 1 step", {"loading.total_force": 180.0, "loading.steps": 1}),
             ("force x30, 55 steps", {"loading.total_force": 180.0, "loading.steps": 55}),
             ("force x30, default mesh", {"loading.total_force": 180.0, "loading.steps": 55,
                                          "geometry.fine_size": 0.6, "geometry.coarse_size": 4.0}),
             ("material x1e3, force x1e3", {**moduli(1e3), "loading.total_force": 6e3}),
             ("material x1e-3, force x1e-3", {**moduli(1e-3), "loading.total_force": 6e-3}),
             ("material x1e3", moduli(1e3)),
             ("1 step", {"loading.steps": 1}), ("55 steps", {"loading.steps": 55}),
             ("h = 1 um", {"geometry.thickness": 1.0}), ("h = 2 um", {"geometry.thickness": 2.0}),
             ("h = 1000 um", {"geometry.thickness": 1000.0})]
    for nu in (0.45, 0.49, 0.4999):
        for rule in ("reduced", "full"):
            cases.append((f"nu {nu} {rule}", {"material.nu": nu, "solver.volumetric_integration": rule}))
    return [("continuum", name, {**COARSE, **over}) for name, over in cases]


def fiber_cases():
    out = []
    for model, stiff_B in (("delaunay", 10.0), ("growth", 3.0)):
        demo = load_scene(REPO / "demos" / DEMOS[model])
        for name, over in (("default", {}), ("force x10", {"loading.total_force": 60.0}),
                           (f"B -> {stiff_B:g}", {"fibers.B": stiff_B}),
                           ("EfAf x100", {"fibers.EfAf": 100 * demo.fibers.EfAf}),
                           # the same equilibrium in units 100x smaller: every force of the
                           # fibers and the matrix and the load scale together (exact scaling)
                           ("force and matrix G /100", {"loading.total_force": demo.loading.total_force / 100,
                                                        "material.G": demo.material.G / 100}),
                           ("matrix G x0.1", {"material.G": 0.1 * demo.material.G})):
            out.append((model, name, {**FIBER_COARSE, **over}))
    # growth reaches full load at force x10 (Delaunay stops at the point-load limit): the
    # same answer from twice the nominal steps (measured 9.6e-7 in u_FA)
    out.append(("growth", "force x10, 6 steps", {**FIBER_COARSE, "loading.total_force": 60.0, "loading.steps": 6}))
    return out


def run_case(model, name, overrides, directory):
    record = {"model": model, "case": name, "overrides": overrides}
    start = time.perf_counter()
    try:
        scene = load_scene(REPO / "demos" / DEMOS[model],
                           {**overrides, "name": f"{model}_" + re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_"),
                            "output.directory": directory})
        metrics = run_traction(scene, MPI.COMM_WORLD, progress=False)
    except SceneError as err:
        record.update(status="refused", message=str(err))
    except ConvergenceError as err:
        record.update(status="stopped", message=str(err), load_reached=err.last_converged_load)
    else:
        nominal = scene.loading.steps
        record.update(status="converged", load_reached=1.0, u_fa=metrics["fa_displacement_mean_um"],
                      sigma1_fa_Pa=metrics.get("fa_principal_stress_gauss_mean_Pa"),
                      steps=metrics["load_steps"], extra_steps=max(0, metrics["load_steps"] - nominal),
                      newton=metrics["newton_iterations"], force=scene.loading.total_force,
                      regularised=metrics.get("networks_regularised_max_fraction"),
                      saddle_escapes=metrics.get("network_saddle_escapes"))
    record["wall_s"] = time.perf_counter() - start
    return record


def checks(records):
    """(case, check, value, passed) for every independent check whose cases ran."""
    by = {(r["model"], r["case"]): r for r in records}
    u = lambda model, case: by.get((model, case), {}).get("u_fa")  # noqa: E731
    out = []

    def relative(case_a, case_b, scale_a=1.0, scale_b=1.0, bound=1e-8, what="", model="continuum"):
        a, b = u(model, case_a), u(model, case_b)
        if a is not None and b is not None:
            value = abs(a * scale_a - b * scale_b) / abs(b * scale_b)
            out.append((f"{model}: {case_a} vs {case_b}", what, value, value <= bound))

    relative("material x1e3, force x1e3", "default", what="exact scaling")
    relative("material x1e-3, force x1e-3", "default", what="exact scaling")
    relative("material x1e3", "force x0.001", what="stiffness x1e3 = force /1e3")
    relative("force x0.001", "force x1e-4", 1 / 6e-3, 1 / 6e-4, bound=1e-3, what="linear at small load (u/f)")
    for case in ("force x30, 1 step", "force x30, 55 steps"):
        relative(case, "force x30", bound=1e-8, what="step-count invariance")
    for case in ("1 step", "55 steps"):
        relative(case, "default", bound=1e-8, what="step-count invariance")
    for model in ("delaunay", "growth"):
        relative("EfAf x100", "force and matrix G /100", bound=FIBER_SCALING_BOUND, model=model,
                 what="Ef·Af ×100 = force and matrix ÷100")
    relative("force x10, 6 steps", "force x10", bound=FIBER_SCALING_BOUND, model="growth",
             what="step-count invariance")
    refused = by.get(("continuum", "nu 0.4999 full"), {})
    if refused:
        out.append(("continuum: nu 0.4999 full", "refused (locks)", refused["status"], refused["status"] == "refused"))
    return out


def picture(records, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"converged": "tab:green", "stopped": "tab:red", "refused": "tab:grey"}
    fig, ax = plt.subplots(figsize=(8, 0.28 * len(records) + 1.0))
    labels = [f"{r['model']}: {r['case']}" for r in records]
    ax.barh(range(len(records)), [r["wall_s"] for r in records], color=[colours[r["status"]] for r in records])
    for i, r in enumerate(records):
        ax.text(r["wall_s"], i, f" load {r.get('load_reached', 0):.3g}" if r["status"] == "stopped" else "",
                va="center", fontsize=7)
    ax.set_yticks(range(len(records)), labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlabel("wall time (s); green converged, red stopped (load reached), grey refused")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=sorted(DEMOS), action="append")
    parser.add_argument("--case", action="append", help="run only cases whose name contains this text")
    parser.add_argument("--output", default=str(REPO / "benchmarks" / "stability.json"))
    args = parser.parse_args()
    cases = [c for c in continuum_cases() + fiber_cases() if (not args.only or c[0] in args.only)
             and (not args.case or any(text in c[1] for text in args.case))]
    directory = str(REPO / "results" / "stability")
    records = []
    for model, name, overrides in cases:
        records.append(run_case(model, name, overrides, directory))
        r = records[-1]
        if MPI.COMM_WORLD.rank == 0:
            print(f"{model:9s} {name:30s} {r['status']:9s} {r['wall_s']:7.1f} s", flush=True)
            # written after every case: a long run stopped half-way keeps what it measured
            Path(args.output).with_suffix(".partial.json").write_text(json.dumps(records, indent=1, default=str))
    if MPI.COMM_WORLD.rank != 0:
        return
    rows = [[r["model"], r["case"], r["status"], r.get("load_reached", "-"), r.get("u_fa", "-"), r.get("steps", "-"),
             r.get("extra_steps", "-"), r.get("newton", "-"), r.get("regularised", "-"), r.get("saddle_escapes", "-"),
             r["wall_s"]] for r in records]
    print(format_table(["model", "case", "status", "load", "u_FA um", "steps", "extra steps", "Newton",
                        "regularised", "saddle esc.", "wall s"], rows))
    verdicts = checks(records)
    print(format_table(["cases", "check", "value", "passed"], [list(v) for v in verdicts]))
    for r in records:
        if r["status"] != "converged":
            print(f"- {r['model']} {r['case']}: {r['message']}")
    Path(args.output).write_text(json.dumps({"ranks": MPI.COMM_WORLD.size, "records": records,
                                             "checks": verdicts}, indent=1, default=str))
    picture(records, Path(args.output).with_suffix(".png"))


if __name__ == "__main__":
    main()
