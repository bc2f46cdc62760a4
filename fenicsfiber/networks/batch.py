"""numba driver over a batch of quadrature points, each with its own network state.

Per point: a predictor (the last solve's dx/dF times ΔF where that moves no node far and has
no more energy than the affine increment, else the affine increment), then
``kernel.solve_network``; a network that fails is retried from the affine start, then by
continuation from the last converged F in sub-increments, and last (if the options ask
for it) with a fallback tether that is made ten times stiffer while it still fails,
reported as REGULARISED.  Failed points keep their last converged positions.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from fenicsfiber.networks.energy_terms import affine_increment, energy_change, positions, strain_size
from fenicsfiber.networks.kernel import CONVERGED, NOT_CONVERGED, REGULARISED, STRAIN_FLOOR, solve_network


#: The sensitivity predictor is trusted while it moves no node by more than this many
#: times the largest component of ΔF.
PREDICTOR_BOUND = 5.0


#: The tethered last retry may take this many times max_iterations (weak springs
#: still leave slow near-mechanisms; it runs for a few per cent of networks at most).
FALLBACK_ITERATIONS = 4

#: A tethered retry that fails is repeated this many times, the tether ten times stiffer
#: each time (a failed network cuts the whole macro load step back).
TETHER_ESCALATIONS = 2

#: Sub-increments of the continuation fallback for a network that failed at F.
SUBSTEPS = 4


@njit(cache=True)
def _below_affine_energy(x_predicted, x_last, X, node_dof, fibers, L, EfAf, B, F, F_last, kt):
    """Whether the predicted start has no more energy than the affine one, x_last + (F − F_last) X.
    The solver only ever lowers the energy from its start, and its force test is relative
    to the largest fiber force: from a start that stretches a chain of fibers far (seen
    with a looser bound: λ ≈ 80, forces ~1e294) it accepts the start itself as converged."""
    x_affine = x_last.copy()
    affine_increment(x_affine, X, node_dof, F, F_last)
    pos = np.empty((X.shape[0], 3))
    positions(F, X, node_dof, x_affine, pos)
    dU, _ = energy_change(pos, x_predicted - x_affine, X, node_dof, fibers, L, EfAf, B, F, kt)
    return dU <= 0.0  # False for NaN (an overflowing fiber)


@njit(cache=True)
def _solve_network_k(k, Fq, node_ptr, X, node_dof, fiber_ptr, fibers, L, fiber_map, dof_ptr, colptr,
                     nnz_ptr, rowidx, rowptr, rent_ptr, rowcol, rowoff, inv_a2, EfAf, B, rtol, atol,
                     stress_rtol, tether, max_it, x_int, want_sensitivity, sens, tau, dtau, want_tangent, face, dface):
    """solve_network on library network k, sliced out of the concatenated arrays."""
    n0, n1 = node_ptr[k], node_ptr[k + 1]
    f0, f1 = fiber_ptr[k], fiber_ptr[k + 1]
    d0, d1 = dof_ptr[k], dof_ptr[k + 1]
    z0, z1 = nnz_ptr[k], nnz_ptr[k + 1]
    e0, e1 = rent_ptr[k], rent_ptr[k + 1]
    return solve_network(Fq, X[n0:n1], node_dof[n0:n1], fibers[f0:f1], L[f0:f1], fiber_map[f0:f1],
                         colptr[d0 + k:d1 + k + 1], rowidx[z0:z1], rowptr[d0 + k:d1 + k + 1],
                         rowcol[e0:e1], rowoff[e0:e1], EfAf, B, inv_a2[k], rtol, atol, stress_rtol, tether, max_it,
                         x_int, want_sensitivity, sens, tau, dtau, want_tangent, face, dface)


@njit(cache=True, parallel=True)
def evaluate_batch(F, network_of_point, node_ptr, X, node_dof, fiber_ptr, fibers, L, fiber_map,
                   dof_ptr, colptr, nnz_ptr, rowidx, rowptr, rent_ptr, rowcol, rowoff, inv_a2, EfAf, B,
                   rtol, atol, stress_rtol, tether, fallback_tether, max_it, x_state, x_ptr, sens_state, F_last,
                   has_sens, predictor, prefer_tether,
                   want_tangent, tau, dtau, codes, iterations, residuals, escapes, solve, face, dface):
    """All quadrature points with ``solve[qp]`` in parallel (the others are left as they
    are: the caller linearises them); each has its own interior positions in x_state.
    ``face`` (points × 9) and ``dface`` (points × 81) receive the boundary forces per face
    pair and their derivative where they have columns (points × 0: not asked)."""
    for qp in prange(F.shape[0]):
        if not solve[qp]:
            continue
        k = network_of_point[qp]
        n0, n1 = node_ptr[k], node_ptr[k + 1]
        ndof = dof_ptr[k + 1] - dof_ptr[k]
        x_int = x_state[x_ptr[qp]:x_ptr[qp + 1]]
        sens = sens_state[9 * x_ptr[qp]:9 * x_ptr[qp + 1]].reshape(ndof, 9) if predictor else np.zeros((0, 9))
        Xk = X[n0:n1]
        dofs = node_dof[n0:n1]
        x_start = x_int.copy()
        dF = (F[qp] - F_last[qp]).ravel()
        used_sensitivity = False
        if predictor and has_sens[qp]:
            # first-order predictor along dx/dF, trusted only while it moves nodes by at
            # most a few times the affine increment (near-floppy directions can blow up)
            # and has no more energy than the affine start
            bound = 0.0
            for c in range(9):
                bound = max(bound, abs(dF[c]))
            largest = 0.0
            for i in range(ndof):
                s = 0.0
                for c in range(9):
                    s += sens[i, c] * dF[c]
                x_int[i] += s
                largest = max(largest, abs(s))
            f0, f1 = fiber_ptr[k], fiber_ptr[k + 1]
            used_sensitivity = (largest <= PREDICTOR_BOUND * bound + 1e-12
                                and _below_affine_energy(x_int, x_start, Xk, dofs, fibers[f0:f1], L[f0:f1], EfAf, B,
                                                         F[qp], F_last[qp], tether * EfAf))
            if not used_sensitivity:
                x_int[:] = x_start
        if not used_sensitivity:
            affine_increment(x_int, Xk, dofs, F[qp], F_last[qp])
        code, it, res, esc = NOT_CONVERGED, 0, np.inf, 0
        # a network that once needed the fallback tether goes straight to it (the plain
        # attempts would fail again, at great cost)
        plain = not (prefer_tether[qp] and fallback_tether > tether)
        if plain:
            code, it, res, esc = _solve_network_k(k, F[qp], node_ptr, X, node_dof, fiber_ptr, fibers, L, fiber_map, dof_ptr, colptr,
                    nnz_ptr, rowidx, rowptr, rent_ptr, rowcol, rowoff, inv_a2, EfAf, B, rtol, atol, stress_rtol, tether, max_it, x_int, predictor, sens,
                                                 tau[qp], dtau[qp], want_tangent, face[qp], dface[qp])
            if code != CONVERGED and used_sensitivity:  # retry from the last state, affine start
                x_int[:] = x_start
                affine_increment(x_int, Xk, dofs, F[qp], F_last[qp])
                code, it2, res, esc2 = _solve_network_k(k, F[qp], node_ptr, X, node_dof, fiber_ptr, fibers, L, fiber_map, dof_ptr, colptr,
                    nnz_ptr, rowidx, rowptr, rent_ptr, rowcol, rowoff, inv_a2, EfAf, B, rtol, atol, stress_rtol, tether, max_it, x_int, predictor, sens,
                                                 tau[qp], dtau[qp], want_tangent, face[qp], dface[qp])
                it += it2
                esc += esc2
            if code != CONVERGED and strain_size(F_last[qp]) > STRAIN_FLOOR:
                # continuation: F_last → F in sub-increments from the last state (useless
                # from the unstrained state: there the network problem is scale-invariant)
                x_int[:] = x_start
                F_sub = np.empty((3, 3))
                F_prev = F_last[qp].copy()
                for sub in range(1, SUBSTEPS + 1):
                    for i in range(3):
                        for j in range(3):
                            F_sub[i, j] = F_last[qp, i, j] + sub / SUBSTEPS * (F[qp, i, j] - F_last[qp, i, j])
                    affine_increment(x_int, Xk, dofs, F_sub, F_prev)
                    F_prev[:, :] = F_sub
                    last = want_tangent and sub == SUBSTEPS
                    code, it2, res, esc2 = _solve_network_k(k, F_sub, node_ptr, X, node_dof, fiber_ptr, fibers, L, fiber_map, dof_ptr, colptr,
                    nnz_ptr, rowidx, rowptr, rent_ptr, rowcol, rowoff, inv_a2, EfAf, B, rtol, atol, stress_rtol, tether, max_it, x_int, predictor, sens,
                                                 tau[qp], dtau[qp], last, face[qp], dface[qp])
                    it += it2
                    esc += esc2
                    if code != CONVERGED:
                        break
        strength = fallback_tether
        for _ in range(TETHER_ESCALATIONS + 1):
            if code == CONVERGED or not fallback_tether > tether:
                break
            # last resort, reported as REGULARISED: weak springs from the interior nodes to
            # F X select one equilibrium where the floppy network has a continuum of them
            # (or creeps along near-mechanisms without end); ten times stiffer each retry
            x_int[:] = x_start
            affine_increment(x_int, Xk, dofs, F[qp], F_last[qp])
            code, it2, res, esc2 = _solve_network_k(k, F[qp], node_ptr, X, node_dof, fiber_ptr, fibers, L, fiber_map, dof_ptr, colptr,
                nnz_ptr, rowidx, rowptr, rent_ptr, rowcol, rowoff, inv_a2, EfAf, B, rtol, atol, stress_rtol, strength, FALLBACK_ITERATIONS * max_it, x_int, predictor, sens,
                                             tau[qp], dtau[qp], want_tangent, face[qp], dface[qp])
            it += it2
            esc += esc2
            strength *= 10.0
            if code == CONVERGED:
                code = REGULARISED
                break
        if code != CONVERGED and code != REGULARISED:  # keep the last converged positions, not a failed iterate
            x_int[:] = x_start
        codes[qp], iterations[qp], residuals[qp], escapes[qp] = code, it, res, esc
        if code == REGULARISED:
            prefer_tether[qp] = True
        if code == CONVERGED or code == REGULARISED:
            F_last[qp] = F[qp]
            if predictor:
                has_sens[qp] = True
