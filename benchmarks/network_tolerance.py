"""Network-solver accuracy knobs: stress error against run time.

For growth and Delaunay libraries, each setting of the force tolerance (rtol, × max
|fiber force|) and of the stress criterion (stress_rtol: converged once a full Newton
step would move the network stress by less than this, relative) is timed on

- a warm load path, simple shear γ 0 → 0.3 in 0.01 increments, committing each step
  (how the multiscale coupling calls the kernel), and
- cold single steps from the reference state to γ = 1e-3 and 0.1, and to F = I + 1e-4·N(0, 1)
  (random, compression included: the first macro step of a traction run),

and its stresses are compared with a tight reference (rtol = atol = 1e-11, up to 5000
Newton steps) at the same F from the same start.  Prints a table, writes JSON.

    .venv/bin/python benchmarks/network_tolerance.py [--networks 48]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numba
import numpy as np

from fenicsfiber.io.tables import format_table
from fenicsfiber.networks import FiberParameters
from fenicsfiber.networks.library import generate
from fenicsfiber.networks.model import CompiledLibrary, NetworkModel, SolverOptions

B_OF = {"growth": 0.2, "delaunay": 3.0}
TIGHT = SolverOptions(rtol=1e-11, atol=1e-11, max_iterations=5000)
SETTINGS = [  # (rtol, stress_rtol, fallback_tether, max_iterations); None: --max-iterations
    (1e-8, 0.0, 0.0, None), (1e-6, 0.0, 0.0, None), (1e-5, 0.0, 0.0, None), (1e-4, 0.0, 0.0, None),
    (1e-8, 1e-8, 0.0, None), (1e-8, 1e-6, 0.0, None), (1e-8, 1e-4, 0.0, None),
    (1e-8, 1e-6, 1e-6, 300),  # the growth scenes' setting
]
RAMP = np.arange(1, 31) * 0.01


def shear(gamma, n):
    F = np.tile(np.eye(3), (n, 1, 1))
    F[:, 0, 1] = gamma
    return F


def run_path(lib, fibers, options, gammas, reference=None):
    """τ at every step of the path (committed), iterations, failures and seconds; with
    ``reference`` (options) each step's converged states are also re-solved tightly."""
    n = len(lib.networks)
    model = NetworkModel(lib, fibers, np.arange(n), options)
    taus, iterations, failures, errors, seconds, regularised = [], [], 0, [], 0.0, 0
    for gamma in gammas if gammas is not None else [None]:
        F = shear(gamma, n) if gamma is not None else np.eye(3) + 1e-4 * np.random.default_rng(1).standard_normal((n, 3, 3))
        start = time.perf_counter()
        tau, _, _, report = model.solve(F, tangent=True, raise_on_failure=False)
        seconds += time.perf_counter() - start
        iterations.append(report.iterations.copy())
        failures += int((~report.converged).sum())
        if reference is not None:  # tighten from the very state this setting reached
            tight = NetworkModel(lib, fibers, np.arange(n), reference)
            tight.x[:], tight.F_last[:] = model.x, model.F_last
            tau_ref = tight.solve(F, raise_on_failure=False)[0]
            err = np.linalg.norm(tau - tau_ref, axis=(1, 2)) / np.linalg.norm(tau_ref, axis=(1, 2))
            errors.append(err[np.isfinite(err)])
        model.commit()
        taus.append(tau)
        regularised += int(report.regularised.sum())
    its = np.concatenate(iterations)
    errs = np.concatenate(errors) if errors else np.array([np.nan])
    return {"seconds": seconds, "steps_median": float(np.median(its)), "steps_p90": float(np.percentile(its, 90)),
            "steps_max": int(its.max()), "failures": failures, "regularised": regularised,
            "stress_error_median": float(np.median(errs)), "stress_error_max": float(errs.max())}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", type=int, default=48)
    parser.add_argument("--seed", type=int, default=2016)
    parser.add_argument("--max-iterations", type=int, default=1000)
    parser.add_argument("--output", default=str(Path(__file__).with_suffix(".json")))
    args = parser.parse_args()
    numba.set_num_threads(1)
    results = []
    for kind in ("growth", "delaunay"):
        lib = CompiledLibrary(generate(kind, args.networks, args.seed)[0])
        fibers = FiberParameters(EfAf=1.0, B=B_OF[kind], volume_fraction=0.01, fiber_radius=0.05)
        run_path(lib, fibers, SolverOptions(), [0.01])  # compile outside the timings
        for rtol, stress_rtol, fallback, max_iterations in SETTINGS:
            options = SolverOptions(rtol=rtol, stress_rtol=stress_rtol, fallback_tether=fallback,
                                    max_iterations=max_iterations or args.max_iterations)
            for case, gammas in (("ramp 0→0.3", RAMP), ("cold 1e-3", [1e-3]), ("cold 0.1", [0.1]),
                                 ("cold random 1e-4", None)):
                row = run_path(lib, fibers, options, gammas, reference=TIGHT)
                gammas = [None] if gammas is None else gammas
                row.update(type=kind, case=case, rtol=rtol, stress_rtol=stress_rtol, fallback_tether=fallback,
                           max_iterations=options.max_iterations,
                           ms_per_network_solve=row["seconds"] / (len(gammas) * args.networks) * 1e3)
                results.append(row)
    headers = ["type", "case", "rtol", "stress_rtol", "fallback", "max it", "ms/solve", "median", "p90", "max", "failed",
               "regularised", "err median", "err max"]
    print(format_table(headers, [[r["type"], r["case"], r["rtol"], r["stress_rtol"], r["fallback_tether"],
                                  r["max_iterations"], r["ms_per_network_solve"],
                                  r["steps_median"], r["steps_p90"], r["steps_max"], r["failures"],
                                  r["regularised"], r["stress_error_median"], r["stress_error_max"]] for r in results]))
    Path(args.output).write_text(json.dumps(results, indent=2))
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
