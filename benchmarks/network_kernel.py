"""Network kernel speed: per type, dofs, time per Newton iteration and per warm-started
solve (simple shear γ 0.29 → 0.30), tangent cost, networks per second on 1 and 2
threads, Newton-step distribution, and the same work done by a straightforward
reference (a Python loop over networks, numpy assembly, scipy.sparse spsolve) with
the same number of Newton iterations per network and the same static condensation
(nine right-hand sides), set against the kernel's solve + tangent on one thread.  Prints a table, writes JSON.

With the predictor on (the default), every converged solve already factorises the
exact Hessian and computes dx/dF for the next prediction, so the tangent column is the
extra cost of dτ/dF alone.  Each type runs twice: with the kernel's default solver
options (force residual to 1e-8) and with the ``[network.solver]`` options of its
traction demo where it has one (growth: the default preset's ``stress_rtol``, converged on the stress).

    .venv/bin/python benchmarks/network_kernel.py [--networks 24]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
import warnings
from pathlib import Path

import numba
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import MatrixRankWarning, spsolve

from fenicsfiber.io.tables import format_table
from fenicsfiber.networks import FiberParameters, fiber_force, fiber_stiffness
from fenicsfiber.networks.library import generate
from fenicsfiber.networks.model import CompiledLibrary, NetworkModel, SolverOptions, deformed_positions
from fenicsfiber.scenes import load_scene

B_OF = {"growth": 0.2, "delaunay": 3.0}
DEMOS = Path(__file__).resolve().parent.parent / "demos"


def demo_solver_options(kind: str) -> dict:
    """The network solver options of ``demos/<kind>_traction.toml`` as resolved (with the
    stress tolerance its default preset fills in, growth) where they differ from the
    kernel's defaults ({} if nowhere)."""
    resolved = load_scene(DEMOS / f"{kind}_traction.toml").network.solver
    defaults = dataclasses.asdict(SolverOptions())
    return {name: value for name, value in resolved.items() if value != defaults[name]}


def shear(gamma, n):
    F = np.tile(np.eye(3), (n, 1, 1))
    F[:, 0, 1] = gamma
    return F


def reference_system(net, x, EfAf, B):
    """Interior forces g, stiffness K (scipy CSC) and the boundary coupling R = ∂g/∂F
    (interior rows, 9 columns), numpy-vectorised over fibers."""
    interior = net.interior
    index = -np.ones(len(net.nodes), np.int64)
    index[interior] = np.arange(len(interior))
    f = net.fibers
    d = x[f[:, 1]] - x[f[:, 0]]
    l = np.linalg.norm(d, axis=1)
    n = d / l[:, None]
    lam = l / net.lengths
    T = fiber_force(lam, EfAf, B)
    k = fiber_stiffness(lam, EfAf, B) / net.lengths
    Kf = (k - T / l)[:, None, None] * n[:, :, None] * n[:, None, :] + (T / l)[:, None, None] * np.eye(3)
    g = np.zeros((len(interior), 3))
    rows, cols, vals = [], [], []
    for end, sign in ((1, 1.0), (0, -1.0)):
        a = index[f[:, end]]
        m = a >= 0
        np.add.at(g, a[m], sign * T[m, None] * n[m])
    for (ea, eb, sign) in ((0, 0, 1.0), (1, 1, 1.0), (0, 1, -1.0), (1, 0, -1.0)):
        a, b = index[f[:, ea]], index[f[:, eb]]
        m = (a >= 0) & (b >= 0)
        r = (3 * a[m, None, None] + np.arange(3)[None, :, None]) + 0 * np.arange(3)[None, None, :]
        c = (3 * b[m, None, None] + np.arange(3)[None, None, :]) + 0 * np.arange(3)[None, :, None]
        rows.append(r.ravel()), cols.append(c.ravel()), vals.append((sign * Kf[m]).ravel())
    K = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(3 * len(interior),) * 2)
    R = np.zeros((3 * len(interior), 9))
    for ea, eb in ((0, 1), (1, 0)):  # interior end a, boundary end b: ∂g_a/∂F = K_f X_b
        a, b = index[f[:, ea]], index[f[:, eb]]
        for i in np.flatnonzero((a >= 0) & (b < 0)):
            R[3 * a[i]:3 * a[i] + 3] += np.einsum("rk,l->rkl", Kf[i], net.nodes[f[i, eb]]).reshape(3, 9)
    return g, K, R


@np.errstate(all="ignore")  # singular floppy Hessians make spsolve warn; it is timed as is
def reference_solve(net, x, EfAf, B, iterations):
    """Plain Newton with scipy spsolve, ``iterations`` steps, then the static condensation
    the kernel also does (dx/dF = K⁻¹ R, nine right-hand sides): the same work."""
    interior = net.interior
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MatrixRankWarning)
        for _ in range(iterations):
            g, K, _ = reference_system(net, x, EfAf, B)
            step = spsolve(K, -g.ravel())
            x = x.copy()
            x[interior] += step.reshape(-1, 3)
        _, K, R = reference_system(net, x, EfAf, B)
        spsolve(K, R)
    return x


def bench(kind, count, seed, solver=None):
    networks, _ = generate(kind, count, seed)
    lib = CompiledLibrary(networks)
    fibers = FiberParameters(EfAf=1.0, B=B_OF[kind], volume_fraction=0.01, fiber_radius=0.05)
    model = NetworkModel(lib, fibers, np.arange(count), SolverOptions(**(solver or {})))
    ramp_steps = []
    for gamma in np.arange(1, 30) * 0.01:  # the path 0 → 0.29 in 0.01 increments
        _, _, _, report = model.solve(shear(gamma, count), tangent=True, raise_on_failure=False)
        ramp_steps.append(report.iterations.copy())
        model.commit()
    target, committed = shear(0.30, count), shear(0.29, count)
    rows = {}
    for threads in (1, 2):
        numba.set_num_threads(threads)
        start = time.perf_counter()
        _, _, _, report = model.solve(target, tangent=True, raise_on_failure=False)
        solve_tangent = time.perf_counter() - start
        model.rollback()
        start = time.perf_counter()
        model.solve(target, tangent=False, raise_on_failure=False)
        solve_only = time.perf_counter() - start
        # at the committed F (every evaluation starts from the committed state, so not at
        # the target): no iterations, so these are overhead and tangent alone
        start = time.perf_counter()
        model.solve(committed, tangent=False, raise_on_failure=False)
        overhead = time.perf_counter() - start
        start = time.perf_counter()
        _, _, _, at_rest = model.solve(committed, tangent=True, raise_on_failure=False)
        tangent_only = time.perf_counter() - start - overhead
        rest_iterations = int(at_rest.iterations.sum())
        model.rollback()
        rows[threads] = (solve_tangent, solve_only, overhead, tangent_only)
    numba.set_num_threads(2)
    steps = report.iterations
    total_steps = max(int(steps.sum()), 1)
    solve_tangent, solve_only, overhead, tangent_only = rows[1]
    per_iteration = max(solve_only - overhead, 1e-12) / total_steps
    # reference: the same number of iterations per network, from the same warm start
    start = time.perf_counter()
    for point, net in enumerate(networks):
        x = deformed_positions(model, point, model.F_last[point])
        x = x + (net.nodes @ (target[point] - model.F_last[point]).T) * (~net.boundary)[:, None]
        x[net.boundary] = net.nodes[net.boundary] @ target[point].T
        reference_solve(net, x, 1.0, B_OF[kind], max(int(steps[point]), 1))
    reference = time.perf_counter() - start
    ramp = np.concatenate(ramp_steps + [steps])
    return {
        "type": kind, "solver": "demo" if solver else "default", "networks": count,
        "interior_dofs_mean": float(lib.ndof.mean()),
        "fibers_mean": float(np.mean([len(n.fibers) for n in networks])),
        "time_per_iteration_ms": per_iteration * 1e3,
        "warm_solve_ms_per_network": solve_only / count * 1e3,
        "warm_solve_and_tangent_ms_per_network_1_thread": solve_tangent / count * 1e3,
        "warm_solve_and_tangent_ms_per_network_2_threads": rows[2][0] / count * 1e3,
        "tangent_extra_cost_in_iterations": tangent_only / count / max(per_iteration, 1e-12),
        "iterations_at_committed_state": rest_iterations,
        "networks_per_second_1_thread": count / solve_tangent,
        "networks_per_second_2_threads": count / rows[2][0],
        "reference_ms_per_network": reference / count * 1e3,
        "speedup_vs_reference_per_core": reference / solve_tangent,
        "steps_median": float(np.median(steps)), "steps_p90": float(np.percentile(steps, 90)),
        "steps_max": int(steps.max()), "converged_fraction": float(report.converged.mean()),
        "ramp_steps_median": float(np.median(ramp)), "ramp_steps_p90": float(np.percentile(ramp, 90)),
        "ramp_steps_max": int(ramp.max()),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", type=int, default=24)
    parser.add_argument("--seed", type=int, default=2016)
    parser.add_argument("--output", default=str(Path(__file__).with_suffix(".json")))
    args = parser.parse_args()
    # compile once outside the timings
    bench("delaunay", 2, args.seed)
    results = []
    for kind in ("growth", "delaunay"):
        demo = demo_solver_options(kind)
        results += [bench(kind, args.networks, args.seed, solver) for solver in [None] + ([demo] if demo else [])]
    keys = list(results[0])[2:]
    print(format_table(["quantity"] + [f"{r['type']} ({r['solver']})" for r in results],
                       [[k] + [r[k] for r in results] for k in keys]))
    Path(args.output).write_text(json.dumps(results, indent=2))
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
