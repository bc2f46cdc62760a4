"""Network kernel, part by part: µs per call of each piece of a Newton iteration and of
the final stress and tangent, per library network at its equilibrium under simple shear
γ = 0.05, each timed in a numba loop (no dispatch), one thread.  Prints the median over
the networks of each type, writes JSON.

A Newton iteration of the kernel is an assembly, one or two factorisations (an exact
attempt that stops at the first negative pivot, then the modified Hessian's), a solve,
line-search trials and, with ``stress_rtol``, a stress-change test; a converged solve adds
the stress, tangent and dx/dF.  Set against ``network_kernel.py``'s time per iteration,
this says which part a faster kernel has to shorten.

    .venv/bin/python benchmarks/network_kernel_parts.py [--networks 8] [--repeats 2000]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numba
import numpy as np
from numba import njit

from fenicsfiber.io.tables import format_table
from fenicsfiber.networks import FiberParameters
from fenicsfiber.networks import energy_terms as terms
from fenicsfiber.networks import sparse_ldl
from fenicsfiber.networks.condensation import stress_and_tangent
from fenicsfiber.networks.library import generate
from fenicsfiber.networks.model import CompiledLibrary, NetworkModel, deformed_positions
from fenicsfiber.networks.symbolic import analyse
from network_kernel import B_OF, shear

GAMMA = 0.05
EFAF = 1.0


@njit
def _assemble(n, pos, fibers, L, B, node_dof, fiber_map, g, A, A_mod, state):
    for _ in range(n):
        terms.assemble(pos, fibers, L, EFAF, B, node_dof, fiber_map, g, A, A_mod, state)


@njit
def _factorise(n, A, Lv, colptr, rowidx, rowptr, rowcol, rowoff, signs):
    for _ in range(n):
        Lv[:] = A
        sparse_ldl.factorise(colptr, rowidx, rowptr, rowcol, rowoff, Lv, signs, 1e-6, True)


@njit
def _solve(n, colptr, rowidx, Lv, signs, g, step):
    for _ in range(n):
        step[:] = g
        sparse_ldl.solve(colptr, rowidx, Lv, signs, step)


@njit
def _solve_upper_unit(n, colptr, rowidx, Lv, signs, step, j):
    for _ in range(n):
        step[:] = 0.0
        step[j] = 1.0
        sparse_ldl.solve_upper_unit(colptr, rowidx, Lv, signs, step, j)


@njit
def _line_search_trial(n, pos, step, X, node_dof, fibers, L, B, F):
    total = 0.0
    for _ in range(n):
        total += terms.energy_change(pos, step, X, node_dof, fibers, L, EFAF, B, F, 0.0)[0]
    return total


@njit
def _stress_change(n, pos, step, node_dof, fibers, state):
    total = 0.0
    for _ in range(n):
        total += terms.stress_change(pos, step, node_dof, fibers, state)[0]
    return total


@njit
def _columns_solve(n, colptr, rowidx, Lv, signs, R, Z):
    for _ in range(n):
        Z[:, :] = R
        sparse_ldl.solve_columns(colptr, rowidx, Lv, signs, Z)


@njit
def _stress_and_tangent(n, pos, X, node_dof, fibers, state, colptr, rowidx, Lv, signs, tau, dtau, sens, tangent):
    for _ in range(n):
        stress_and_tangent(pos, X, node_dof, fibers, state, 1.0, 0.0, colptr, rowidx, Lv, signs,
                           tau, dtau, np.zeros(0), np.zeros(0), sens, tangent, tangent)


def _microseconds(loop, repeats, *args):
    loop(1, *args)  # compiled outside the timing
    best = np.inf
    for _ in range(3):  # the best of three: these machines are shared
        start = time.perf_counter()
        loop(repeats, *args)
        best = min(best, (time.perf_counter() - start) / repeats)
    return best * 1e6


def node_block_updates(pattern) -> int:
    """Rows updated by earlier nodes in the node-blocked factorisation (9 multiply-adds each)."""
    count = 0
    for J in range(0, pattern.ndof, 3):
        for t in range(pattern.rowptr[J], pattern.rowptr[J + 1], 3):
            count += pattern.colptr[pattern.rowcol[t] + 1] - pattern.rowoff[t]
    return int(count)


def parts(kind: str, count: int, seed: int, repeats: int) -> list[dict]:
    networks, _ = generate(kind, count, seed)
    B = B_OF[kind]
    model = NetworkModel(CompiledLibrary(networks), FiberParameters(EfAf=EFAF, B=B, volume_fraction=0.01,
                                                                    fiber_radius=0.05), np.arange(count))
    F = shear(GAMMA, count)
    model.solve(F, raise_on_failure=False)
    rows = []
    for k, net in enumerate(networks):
        p = analyse(net)
        X, fibers, L = net.nodes.astype(np.float64), net.fibers.astype(np.int64), net.lengths
        pos = deformed_positions(model, k, F[k])
        ndof, nnz = p.ndof, len(p.rowidx)
        g, A, A_mod, Lv = np.empty(ndof), np.empty(nnz), np.empty(nnz), np.empty(nnz)
        signs, step = np.zeros(ndof), np.empty(ndof)
        state = np.empty((len(fibers), terms.FIBER_STATE))
        terms.assemble(pos, fibers, L, EFAF, B, p.node_dof, p.fiber_map, g, A, A_mod, state)
        trial = 1e-3 * np.random.default_rng(k).standard_normal(ndof)  # a short line-search step
        row = {"network": k, "interior_dofs": ndof, "fibers": len(fibers), "factor_entries": nnz,
               "node_block_updates": node_block_updates(p)}
        row["assembly_us"] = _microseconds(_assemble, repeats, pos, fibers, L, B, p.node_dof, p.fiber_map, g, A,
                                           A_mod, state)
        row["factorisation_modified_us"] = _microseconds(_factorise, repeats, A_mod, Lv, p.colptr, p.rowidx,
                                                         p.rowptr, p.rowcol, p.rowoff, signs)
        row["factorisation_exact_us"] = _microseconds(_factorise, repeats, A, Lv, p.colptr, p.rowidx, p.rowptr,
                                                      p.rowcol, p.rowoff, signs)
        row["solve_us"] = _microseconds(_solve, repeats, p.colptr, p.rowidx, Lv, signs, trial, step)
        # the kernel's direction L̃⁻ᵀ e_j at a negative pivot j (its cost is j's elimination
        # subtree), at the middle dof where the exact Hessian has none
        negative = np.flatnonzero(signs < 0)
        j = int(negative[0]) if len(negative) else ndof // 2
        row["negative_curvature_direction_us"] = _microseconds(_solve_upper_unit, repeats, p.colptr, p.rowidx, Lv,
                                                               signs, step, j)
        row["line_search_trial_us"] = _microseconds(_line_search_trial, repeats, pos, trial, X, p.node_dof, fibers,
                                                    L, B, F[k])
        row["stress_change_test_us"] = _microseconds(_stress_change, repeats, pos, trial, p.node_dof, fibers, state)
        tau, dtau, sens = np.zeros((3, 3)), np.zeros(81), np.zeros((ndof, 9))
        row["stress_tangent_and_dxdF_us"] = _microseconds(_stress_and_tangent, repeats, pos, X, p.node_dof, fibers,
                                                          state, p.colptr, p.rowidx, Lv, signs, tau, dtau, sens, True)
        row["stress_alone_us"] = _microseconds(_stress_and_tangent, repeats, pos, X, p.node_dof, fibers, state,
                                               p.colptr, p.rowidx, Lv, signs, tau, dtau, sens, False)
        R = np.random.default_rng(k).standard_normal((ndof, 9))
        row["nine_column_solve_us"] = _microseconds(_columns_solve, repeats, p.colptr, p.rowidx, Lv, signs, R,
                                                    R.copy())
        rows.append(row)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", type=int, default=8)
    parser.add_argument("--seed", type=int, default=2016)
    parser.add_argument("--repeats", type=int, default=2000)
    parser.add_argument("--output", default=str(Path(__file__).with_suffix(".json")))
    args = parser.parse_args()
    numba.set_num_threads(1)
    results = {kind: parts(kind, args.networks, args.seed, args.repeats) for kind in ("growth", "delaunay")}
    keys = [k for k in results["growth"][0] if k != "network"]
    print(format_table(["median over networks"] + list(results),
                       [[k] + [float(np.median([r[k] for r in results[kind]])) for kind in results] for k in keys]))
    Path(args.output).write_text(json.dumps({"gamma": GAMMA, "seed": args.seed, "networks": results}, indent=2))
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
