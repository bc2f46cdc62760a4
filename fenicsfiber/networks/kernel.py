"""numba kernels: equilibrium of one network for a given F, and its stress and tangent.

Per network the unknowns are the interior node positions (nondimensional).  The
energy U = Σ_f ∫ T dl is minimised by Newton's method with safeguards for floppy
(ball-joint, connectivity-3) networks:

- the exact Hessian where it is positive semidefinite (quadratic convergence near a
  stable equilibrium); where it is not (compressed fibers), the Hessian without the
  compressed fibers' negative geometric stiffness, which is positive semidefinite;
- zero pivots of the LDLᵀ factor are dropped, so steps have no component along exact
  zero-energy modes, where the equilibrium is not unique;
- an Armijo backtracking line search on the energy change, summed fiber by fiber as
  ∫ T dl with each Δl computed from the step itself (U_new − U_old cancels near
  convergence, and so does l₁ − l₀).

Convergence: max |interior force| ≤ atol·EfAf·max|E| + rtol·max |fiber force|, or, with
stress_rtol > 0, a full exact Newton step that would move the network stress by less
than stress_rtol (relative; the same strain-scaled floor): floppy growth networks creep
along near-mechanisms for hundreds of steps after their stress has stopped moving.
The tangent comes from static condensation, reusing the last Newton factorisation
when that was a full exact step; the interior sensitivity dx/dF is also the
predictor for the next F.  Tried and measured worse here: Levenberg–Marquardt
shifts, |D| (saddle-free) steps, minimal-shift steps (see the closing notes).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from fenicsfiber.networks.sparse_ldl import factorise as _factorise, solve as _solve

_GAUSS_S = np.array([0.5 - 0.5 * math.sqrt(0.6), 0.5, 0.5 + 0.5 * math.sqrt(0.6)])
_GAUSS_W = np.array([5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0])

#: Return codes of ``solve_network``.
CONVERGED, NOT_CONVERGED, NON_FINITE = 0, 1, 2


@njit(cache=True)
def _positions(F, X, node_dof, x_int, pos):
    for a in range(X.shape[0]):
        d = node_dof[a]
        if d < 0:
            for i in range(3):
                pos[a, i] = F[i, 0] * X[a, 0] + F[i, 1] * X[a, 1] + F[i, 2] * X[a, 2]
        else:
            for i in range(3):
                pos[a, i] = x_int[d + i]


@njit(cache=True)
def _fiber_state(pos, fibers, L, EfAf, B, f, out_n):
    p, q = fibers[f, 0], fibers[f, 1]
    l2 = 0.0
    for i in range(3):
        out_n[i] = pos[q, i] - pos[p, i]
        l2 += out_n[i] ** 2
    l = math.sqrt(l2)
    for i in range(3):
        out_n[i] /= l
    lam = l / L[f]
    ex = math.exp(0.5 * B * (lam * lam - 1.0))
    T = EfAf / B * (ex - 1.0)
    k = EfAf * lam * ex / L[f]
    return l, T, k


@njit(cache=True)
def _fiber_force(l, L, EfAf, B):
    lam = l / L
    return EfAf / B * math.expm1(0.5 * B * (lam * lam - 1.0))


@njit(cache=True)
def _assemble(pos, fibers, L, EfAf, B, node_dof, fiber_map, g, vals, vals_mod):
    """Interior gradient g, exact Hessian values and the positive semidefinite
    modification without the compressed fibers' (negative) geometric stiffness;
    returns max |T| over fibers."""
    g[:] = 0.0
    vals[:] = 0.0
    vals_mod[:] = 0.0
    n = np.empty(3)
    tmax = 0.0
    for f in range(fibers.shape[0]):
        l, T, k = _fiber_state(pos, fibers, L, EfAf, B, f, n)
        tmax = max(tmax, abs(T))
        p, q = fibers[f, 0], fibers[f, 1]
        dp, dq = node_dof[p], node_dof[q]
        for i in range(3):
            if dq >= 0:
                g[dq + i] += T * n[i]
            if dp >= 0:
                g[dp + i] -= T * n[i]
        if dp < 0 and dq < 0:
            continue
        geo = T / l
        geo_mod = max(T, 0.0) / l
        for block in range(4):
            sign = 1.0 if block < 2 else -1.0
            for r in range(3):
                for c in range(3):
                    at = fiber_map[f, 9 * block + 3 * r + c]
                    if at >= 0:
                        nn = n[r] * n[c]
                        eye = 1.0 if r == c else 0.0
                        vals[at] += sign * ((k - geo) * nn + geo * eye)
                        vals_mod[at] += sign * ((k - geo_mod) * nn + geo_mod * eye)
    return tmax


@njit(cache=True)
def _residual_max(pos, fibers, L, EfAf, B, node_dof, g):
    """max |interior force| at pos (g is scratch, left holding the forces)."""
    g[:] = 0.0
    n = np.empty(3)
    for f in range(fibers.shape[0]):
        l, T, k = _fiber_state(pos, fibers, L, EfAf, B, f, n)
        dp, dq = node_dof[fibers[f, 0]], node_dof[fibers[f, 1]]
        for i in range(3):
            if dq >= 0:
                g[dq + i] += T * n[i]
            if dp >= 0:
                g[dp + i] -= T * n[i]
    r = 0.0
    for i in range(len(g)):
        r = max(r, abs(g[i]))
    return r


@njit(cache=True)
def _energy_change(pos, step, node_dof, fibers, L, EfAf, B):
    """U(x + step) − U(x) summed fiber by fiber as ∫ T dl (3-point Gauss), so two large
    totals never cancel, with each Δl taken from the step itself,
    Δl = Δd·(2d + Δd)/(l₀ + l₁), not as l₁ − l₀; also Σ |ΔU_f| for a round-off check."""
    dU = 0.0
    size = 0.0
    dd = np.empty(3)
    for f in range(fibers.shape[0]):
        p, q = fibers[f, 0], fibers[f, 1]
        dp, dq = node_dof[p], node_dof[q]
        l0sq = 0.0
        num = 0.0
        for i in range(3):
            d = pos[q, i] - pos[p, i]
            dd[i] = (step[dq + i] if dq >= 0 else 0.0) - (step[dp + i] if dp >= 0 else 0.0)
            l0sq += d * d
            num += dd[i] * (2.0 * d + dd[i])
        l0 = math.sqrt(l0sq)
        l1 = math.sqrt(max(l0sq + num, 0.0))
        dl = num / (l0 + l1)
        acc = 0.0
        for s in range(3):
            acc += _GAUSS_W[s] * _fiber_force(l0 + _GAUSS_S[s] * dl, L[f], EfAf, B)
        dU += dl * acc
        size += abs(dl * acc)
    return dU, size


@njit(cache=True)
def _stress_change(pos, step, node_dof, fibers, L, EfAf, B):
    """‖δ(Σ_b x_b ⊗ f_b)‖ predicted by the linearised interior step, and ‖Σ_b x_b ⊗ f_b‖
    (Frobenius; τ is these times 1/a²): how much the stress would still move."""
    n = np.empty(3)
    df = np.empty(3)
    change = np.zeros((3, 3))
    total = np.zeros((3, 3))
    for f in range(fibers.shape[0]):
        p, q = fibers[f, 0], fibers[f, 1]
        dp, dq = node_dof[p], node_dof[q]
        if dp >= 0 and dq >= 0:
            continue
        l, T, k = _fiber_state(pos, fibers, L, EfAf, B, f, n)
        for b, sign in ((p, -1.0), (q, 1.0)):  # the sign convention of _stress_and_tangent
            if node_dof[b] < 0:
                for i in range(3):
                    for j in range(3):
                        total[i, j] += pos[b, i] * sign * T * n[j]
        if dp < 0 and dq < 0:
            continue
        a, b = (p, q) if dp >= 0 else (q, p)  # a interior, b boundary
        da = node_dof[a]
        geo = T / l
        for r in range(3):
            s = 0.0
            for c in range(3):
                s += ((k - geo) * n[r] * n[c] + (geo if r == c else 0.0)) * step[da + c]
            df[r] = s
        for i in range(3):
            for j in range(3):
                change[i, j] += pos[b, i] * df[j]
    return math.sqrt(np.sum(change * change)), math.sqrt(np.sum(total * total))


@njit(cache=True)
def _strain_size(F):
    """max |E_ij|, E = (FᵀF − I)/2 (objective: zero for rigid rotations)."""
    e = 0.0
    for i in range(3):
        for j in range(3):
            c = 0.0
            for k in range(3):
                c += F[k, i] * F[k, j]
            e = max(e, abs(0.5 * (c - (1.0 if i == j else 0.0))))
    return e


@njit(cache=True)
def _stress_converged(pos, step, node_dof, fibers, L, EfAf, B, stress_rtol, floor):
    """The stress is converged when the full exact Newton step would change it by less
    than stress_rtol: the residual left then lies along near-mechanisms, which carry no
    stress (and along which the equilibrium is not unique)."""
    if stress_rtol <= 0.0:
        return False
    change, total = _stress_change(pos, step, node_dof, fibers, L, EfAf, B)
    return change <= stress_rtol * total + floor


@njit(cache=True)
def solve_network(F, X, node_dof, fibers, L, fiber_map, colptr, rowidx, rowptr, rowcol, rowoff,
                  EfAf, B, inv_a2, rtol, atol, stress_rtol, max_it, x_int, want_sensitivity, sens, tau, dtau,
                  want_tangent):
    """Equilibrate one network at F (x_int in/out); fill τ = Jσ (kPa) and, if asked,
    dτ/dF (81 values, [i, j, k, l] = ∂τ_ij/∂F_kl) and the sensitivity dx_int/dF.

    Each step: exact Newton where the Hessian is positive semidefinite, else the
    modified (compressed-fiber geometric stiffness dropped) one; pseudo-inverse
    along zero modes; backtracking until the fiber-wise energy change meets Armijo."""
    ndof = len(colptr) - 1
    nnz = len(rowidx)
    pos = np.empty((X.shape[0], 3))
    trial = np.empty((X.shape[0], 3))
    g = np.empty(ndof)
    A = np.empty(nnz)
    A_mod = np.empty(nnz)
    Lv = np.empty(nnz)
    work = np.zeros(ndof)
    signs = np.zeros(ndof)
    step = np.empty(ndof)
    x_try = np.empty(ndof)
    drop_tol = 1e-11
    reusable = False
    exact = False
    t = 0.0
    _positions(F, X, node_dof, x_int, pos)
    # the absolute tolerances scale with the strain: near F = I every force does, and a
    # fixed floor would accept a nearly affine guess as converged (stress noise of
    # atol/|E| relative, which stalls the macro Newton on its first load steps)
    force_floor = atol * EfAf * _strain_size(F)
    it = 0
    code = NOT_CONVERGED
    res = np.inf
    while True:
        tmax = _assemble(pos, fibers, L, EfAf, B, node_dof, fiber_map, g, A, A_mod)
        res = 0.0
        for i in range(ndof):
            res = max(res, abs(g[i]))
        if not np.isfinite(res):
            code = NON_FINITE
            break
        if res <= force_floor + rtol * tmax:
            code = CONVERGED
            break
        if it >= max_it:
            break
        Lv[:] = A
        exact = _factorise(colptr, rowidx, rowptr, rowcol, rowoff, Lv, work, signs, drop_tol, False)
        if not exact and res <= SADDLE_SWITCH * tmax:
            # near an equilibrium that still has a few unstable (buckling) modes, the
            # modified Hessian converges only linearly: try the exact, indefinite Newton
            # step and take it when it halves the force residual
            Lv[:] = A
            _factorise(colptr, rowidx, rowptr, rowcol, rowoff, Lv, work, signs, drop_tol, True)
            for i in range(ndof):
                step[i] = -g[i]
            _solve(colptr, rowidx, Lv, signs, step)
            if _stress_converged(pos, step, node_dof, fibers, L, EfAf, B, stress_rtol, force_floor):
                code = CONVERGED
                reusable = True
                break
            for i in range(ndof):
                x_try[i] = x_int[i] + step[i]
            _positions(F, X, node_dof, x_try, trial)
            r_try = _residual_max(trial, fibers, L, EfAf, B, node_dof, work)
            work[:] = 0.0
            if r_try <= 0.5 * res:  # False for NaN
                x_int[:] = x_try
                pos[:] = trial
                it += 1
                reusable = False  # the step may be long along near-mechanisms
                continue
        if not exact:
            Lv[:] = A_mod
            _factorise(colptr, rowidx, rowptr, rowcol, rowoff, Lv, work, signs, drop_tol, True)
        for i in range(ndof):
            step[i] = -g[i]
        _solve(colptr, rowidx, Lv, signs, step)
        slope = 0.0
        for i in range(ndof):
            slope += g[i] * step[i]
        if exact and _stress_converged(pos, step, node_dof, fibers, L, EfAf, B, stress_rtol, force_floor):
            code = CONVERGED
            reusable = True  # Lv is the exact factorisation at this very state
            break
        if not slope < 0.0:  # no descent left along this factorisation: steepest descent
            for i in range(ndof):
                step[i] = -g[i] / (abs(A_mod[colptr[i]]) + 1e-300)
            slope = 0.0
            for i in range(ndof):
                slope += g[i] * step[i]
        t = 1.0
        for _ in range(40):
            for i in range(ndof):
                x_try[i] = t * step[i]
            dU, size = _energy_change(pos, x_try, node_dof, fibers, L, EfAf, B)
            if np.isfinite(dU) and (dU <= 1e-4 * t * slope or (t == 1.0 and abs(dU) <= 1e-13 * size)):
                break  # Armijo, or a full step whose energy change is below round-off
            t *= 0.5
        for i in range(ndof):
            x_try[i] = x_int[i] + t * step[i]
        _positions(F, X, node_dof, x_try, trial)
        x_int[:] = x_try
        pos[:] = trial
        it += 1
        moved = 0.0
        for i in range(ndof):
            moved = max(moved, abs(step[i]))
        # the factorisation before a full exact step serves the tangent only when the
        # step was tiny: near-mechanism components make "converged" steps long
        reusable = exact and t == 1.0 and moved <= REUSE_STEP
    if code == CONVERGED and (want_tangent or want_sensitivity) and not reusable:
        # the exact Hessian at the converged state; after a full exact Newton step the
        # factorisation of that step is reused instead (off by O(last step))
        Lv[:] = A
        _factorise(colptr, rowidx, rowptr, rowcol, rowoff, Lv, work, signs, drop_tol, True)
    _stress_and_tangent(pos, X, node_dof, fibers, L, EfAf, B, inv_a2, colptr, rowidx, Lv, signs,
                        tau, dtau, sens, code == CONVERGED and want_tangent,
                        code == CONVERGED and want_sensitivity)
    return code, it, res


@njit(cache=True)
def _stress_and_tangent(pos, X, node_dof, fibers, L, EfAf, B, inv_a2, colptr, rowidx, Lv, signs,
                        tau, dtau, sens, want_tangent, want_sensitivity):
    ndof = len(colptr) - 1
    n = np.empty(3)
    tau[:, :] = 0.0
    M = np.zeros((3, 3))  # Σ_b X_b ⊗ f_b
    need_z = want_tangent or want_sensitivity
    R = np.zeros((ndof, 9)) if need_z else np.zeros((0, 9))
    Kf = np.empty((3, 3))
    for f in range(fibers.shape[0]):
        p, q = fibers[f, 0], fibers[f, 1]
        dp, dq = node_dof[p], node_dof[q]
        if dp >= 0 and dq >= 0:
            continue
        l, T, k = _fiber_state(pos, fibers, L, EfAf, B, f, n)
        for a, sign in ((p, -1.0), (q, 1.0)):
            if node_dof[a] < 0:
                for i in range(3):
                    for j in range(3):
                        tau[i, j] += inv_a2 * pos[a, i] * sign * T * n[j]
                        M[i, j] += X[a, i] * sign * T * n[j]
        if need_z and (dp >= 0 or dq >= 0):
            geo = T / l
            for r in range(3):
                for c in range(3):
                    Kf[r, c] = (k - geo) * n[r] * n[c] + (geo if r == c else 0.0)
            a, b = (p, q) if dp >= 0 else (q, p)  # a interior, b boundary
            da = node_dof[a]
            for r in range(3):
                for kk in range(3):
                    for ll in range(3):
                        R[da + r, 3 * kk + ll] += Kf[r, kk] * X[b, ll]
    if not need_z:
        return
    Z = R  # solved in place: Z = K⁻¹ R = dx_int/dF
    col = np.empty(ndof)
    for c in range(9):
        for i in range(ndof):
            col[i] = Z[i, c]
        _solve(colptr, rowidx, Lv, signs, col)
        for i in range(ndof):
            Z[i, c] = col[i]
    if want_sensitivity:
        for i in range(ndof):
            for c in range(9):
                sens[i, c] = Z[i, c]
    if not want_tangent:
        return
    dtau[:] = 0.0
    for i in range(3):
        for j in range(3):
            for ll in range(3):
                dtau[27 * i + 9 * j + 3 * i + ll] += inv_a2 * M[ll, j]
    Va = np.empty((3, 9))
    Vo = np.empty((3, 9))
    for f in range(fibers.shape[0]):
        p, q = fibers[f, 0], fibers[f, 1]
        if node_dof[p] >= 0 and node_dof[q] >= 0:
            continue
        l, T, k = _fiber_state(pos, fibers, L, EfAf, B, f, n)
        geo = T / l
        for r in range(3):
            for c in range(3):
                Kf[r, c] = (k - geo) * n[r] * n[c] + (geo if r == c else 0.0)
        for a, o in ((p, q), (q, p)):
            if node_dof[a] >= 0:
                continue
            for V, node in ((Va, a), (Vo, o)):
                d = node_dof[node]
                for r in range(3):
                    for c in range(9):
                        if d >= 0:
                            V[r, c] = Z[d + r, c]
                        else:
                            V[r, c] = X[node, c % 3] if c // 3 == r else 0.0
            for j in range(3):
                for c in range(9):
                    s = 0.0
                    for r in range(3):
                        s += Kf[j, r] * (Va[r, c] - Vo[r, c])
                    for i in range(3):
                        dtau[27 * i + 9 * j + c] += inv_a2 * pos[a, i] * s


@njit(cache=True)
def _affine_increment(x_int, X, node_dof, F, F_last):
    for a in range(X.shape[0]):
        d = node_dof[a]
        if d >= 0:
            for i in range(3):
                for j in range(3):
                    x_int[d + i] += (F[i, j] - F_last[i, j]) * X[a, j]


#: Largest last step (nondimensional) after which its factorisation is reused for the tangent.
REUSE_STEP = 1e-8

#: The exact indefinite Newton step is tried once max |residual| ≤ this × max |T|.
SADDLE_SWITCH = 1e-2

#: The sensitivity predictor is trusted while it moves no node by more than this many
#: times the largest component of ΔF.
PREDICTOR_BOUND = 5.0

#: Sub-increments of the continuation fallback for a network that failed at F.
SUBSTEPS = 4


@njit(cache=True)
def _solve_network_k(k, Fq, node_ptr, X, node_dof, fiber_ptr, fibers, L, fiber_map, dof_ptr, colptr,
                     nnz_ptr, rowidx, rowptr, rent_ptr, rowcol, rowoff, inv_a2, EfAf, B, rtol, atol,
                     stress_rtol, max_it, x_int, want_sensitivity, sens, tau, dtau, want_tangent):
    """solve_network on library network k, sliced out of the concatenated arrays."""
    n0, n1 = node_ptr[k], node_ptr[k + 1]
    f0, f1 = fiber_ptr[k], fiber_ptr[k + 1]
    d0, d1 = dof_ptr[k], dof_ptr[k + 1]
    z0, z1 = nnz_ptr[k], nnz_ptr[k + 1]
    e0, e1 = rent_ptr[k], rent_ptr[k + 1]
    return solve_network(Fq, X[n0:n1], node_dof[n0:n1], fibers[f0:f1], L[f0:f1], fiber_map[f0:f1],
                         colptr[d0 + k:d1 + k + 1], rowidx[z0:z1], rowptr[d0 + k:d1 + k + 1],
                         rowcol[e0:e1], rowoff[e0:e1], EfAf, B, inv_a2[k], rtol, atol, stress_rtol, max_it,
                         x_int, want_sensitivity, sens, tau, dtau, want_tangent)


@njit(cache=True, parallel=True)
def evaluate_batch(F, network_of_point, node_ptr, X, node_dof, fiber_ptr, fibers, L, fiber_map,
                   dof_ptr, colptr, nnz_ptr, rowidx, rowptr, rent_ptr, rowcol, rowoff, inv_a2, EfAf, B,
                   rtol, atol, stress_rtol, max_it, x_state, x_ptr, sens_state, F_last, has_sens, predictor,
                   want_tangent, tau, dtau, codes, iterations, residuals):
    """All quadrature points in parallel; each has its own interior positions in x_state."""
    for qp in prange(F.shape[0]):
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
            used_sensitivity = largest <= PREDICTOR_BOUND * bound + 1e-12
            if not used_sensitivity:
                x_int[:] = x_start
        if not used_sensitivity:
            _affine_increment(x_int, Xk, dofs, F[qp], F_last[qp])
        code, it, res = _solve_network_k(k, F[qp], node_ptr, X, node_dof, fiber_ptr, fibers, L, fiber_map, dof_ptr, colptr,
                nnz_ptr, rowidx, rowptr, rent_ptr, rowcol, rowoff, inv_a2, EfAf, B, rtol, atol, stress_rtol, max_it, x_int, predictor, sens,
                                             tau[qp], dtau[qp], want_tangent)
        if code != CONVERGED and used_sensitivity:  # retry from the last state, affine start
            x_int[:] = x_start
            _affine_increment(x_int, Xk, dofs, F[qp], F_last[qp])
            code, it2, res = _solve_network_k(k, F[qp], node_ptr, X, node_dof, fiber_ptr, fibers, L, fiber_map, dof_ptr, colptr,
                nnz_ptr, rowidx, rowptr, rent_ptr, rowcol, rowoff, inv_a2, EfAf, B, rtol, atol, stress_rtol, max_it, x_int, predictor, sens,
                                             tau[qp], dtau[qp], want_tangent)
            it += it2
        if code != CONVERGED:  # continuation: F_last → F in sub-increments from the last state
            x_int[:] = x_start
            F_sub = np.empty((3, 3))
            F_prev = F_last[qp].copy()
            for sub in range(1, SUBSTEPS + 1):
                for i in range(3):
                    for j in range(3):
                        F_sub[i, j] = F_last[qp, i, j] + sub / SUBSTEPS * (F[qp, i, j] - F_last[qp, i, j])
                _affine_increment(x_int, Xk, dofs, F_sub, F_prev)
                F_prev[:, :] = F_sub
                code, it2, res = _solve_network_k(k, F_sub, node_ptr, X, node_dof, fiber_ptr, fibers, L, fiber_map, dof_ptr, colptr,
                nnz_ptr, rowidx, rowptr, rent_ptr, rowcol, rowoff, inv_a2, EfAf, B, rtol, atol, stress_rtol, max_it, x_int, predictor, sens,
                                             tau[qp], dtau[qp], want_tangent and sub == SUBSTEPS)
                it += it2
                if code != CONVERGED:
                    break
        if code != CONVERGED:  # keep the last converged positions, not a failed iterate
            x_int[:] = x_start
        codes[qp], iterations[qp], residuals[qp] = code, it, res
        if code == CONVERGED:
            F_last[qp] = F[qp]
            if predictor:
                has_sens[qp] = True
