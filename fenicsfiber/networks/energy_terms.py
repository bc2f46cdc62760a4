"""numba terms of the network energy: positions, fiber states, gradient and Hessian
assembly, the fiber-wise energy change, the tether regularisation, the predicted
stress change of a step.  Used by ``kernel``; no DOLFINx, no Python objects.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fenicsfiber.networks.fiber_law import tension, tension_and_stiffness

GAUSS_S = np.array([0.5 - 0.5 * math.sqrt(0.6), 0.5, 0.5 + 0.5 * math.sqrt(0.6)])
GAUSS_W = np.array([5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0])

@njit(cache=True)
def positions(F, X, node_dof, x_int, pos):
    for a in range(X.shape[0]):
        d = node_dof[a]
        if d < 0:
            for i in range(3):
                pos[a, i] = F[i, 0] * X[a, 0] + F[i, 1] * X[a, 1] + F[i, 2] * X[a, 2]
        else:
            for i in range(3):
                pos[a, i] = x_int[d + i]


@njit(cache=True)
def fiber_state(pos, fibers, L, EfAf, B, f, out_n):
    p, q = fibers[f, 0], fibers[f, 1]
    l2 = 0.0
    for i in range(3):
        out_n[i] = pos[q, i] - pos[p, i]
        l2 += out_n[i] ** 2
    l = math.sqrt(l2)
    for i in range(3):
        out_n[i] /= l
    T, dT_dstretch = tension_and_stiffness(l / L[f], EfAf, B)
    return l, T, dT_dstretch / L[f]


#: Columns of a fiber-state row (``assemble`` fills one per fiber): length l, tension T,
#: axial stiffness k = dT/dl, unit direction n (three).  The stress-change test and the
#: final stress and tangent read them at the state of the last assembly instead of
#: recomputing each fiber's exponential.
FIBER_STATE = 6


@njit(cache=True)
def assemble(pos, fibers, L, EfAf, B, node_dof, fiber_map, g, vals, vals_mod, state):
    """Interior gradient g, exact Hessian values and the positive semidefinite
    modification without the compressed fibers' (negative) geometric stiffness, and each
    fiber's state at pos (``state``, fibers × FIBER_STATE); returns max |T| over fibers."""
    g[:] = 0.0
    vals[:] = 0.0
    vals_mod[:] = 0.0
    n = np.empty(3)
    block_values = np.empty(9)
    block_values_mod = np.empty(9)
    tmax = 0.0
    for f in range(fibers.shape[0]):
        l, T, k = fiber_state(pos, fibers, L, EfAf, B, f, n)
        state[f, 0], state[f, 1], state[f, 2] = l, T, k
        state[f, 3], state[f, 4], state[f, 5] = n[0], n[1], n[2]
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
        # the four blocks (pp, qq, pq, qp) are ± one 3×3 block: computed once
        for r in range(3):
            for c in range(3):
                nn = n[r] * n[c]
                eye = 1.0 if r == c else 0.0
                block_values[3 * r + c] = (k - geo) * nn + geo * eye
                block_values_mod[3 * r + c] = (k - geo_mod) * nn + geo_mod * eye
        for block in range(4):
            sign = 1.0 if block < 2 else -1.0
            for e in range(9):
                at = fiber_map[f, 9 * block + e]
                if at >= 0:
                    vals[at] += sign * block_values[e]
                    vals_mod[at] += sign * block_values_mod[e]
    return tmax


@njit(cache=True)
def fiber_block(k, T, l, n, out):
    """out = ∂(T n)/∂x_end = (k − T/l) n ⊗ n + (T/l) I: the 3×3 block of one fiber."""
    geo = T / l
    for r in range(3):
        for c in range(3):
            out[r, c] = (k - geo) * n[r] * n[c] + (geo if r == c else 0.0)


@njit(cache=True)
def add_tether_gradient(pos, X, node_dof, F, kt, g):
    """g += kt (x − F X) at the interior nodes: springs of stiffness kt to the affine
    positions (a regularisation of the floppy modes)."""
    if kt == 0.0:
        return
    for a in range(X.shape[0]):
        d = node_dof[a]
        if d < 0:
            continue
        for i in range(3):
            affine = F[i, 0] * X[a, 0] + F[i, 1] * X[a, 1] + F[i, 2] * X[a, 2]
            g[d + i] += kt * (pos[a, i] - affine)


@njit(cache=True)
def add_tether(pos, X, node_dof, F, kt, g, vals, vals_mod, colptr):
    """The tether's gradient and its kt on the diagonal of both Hessians."""
    if kt == 0.0:
        return
    add_tether_gradient(pos, X, node_dof, F, kt, g)
    for i in range(len(colptr) - 1):
        vals[colptr[i]] += kt
        vals_mod[colptr[i]] += kt


@njit(cache=True)
def tether_energy_change(pos, step, X, node_dof, F, kt):
    dU = 0.0
    if kt == 0.0:
        return dU
    for a in range(X.shape[0]):
        d = node_dof[a]
        if d < 0:
            continue
        for i in range(3):
            off = pos[a, i] - (F[i, 0] * X[a, 0] + F[i, 1] * X[a, 1] + F[i, 2] * X[a, 2])
            dU += kt * step[d + i] * (off + 0.5 * step[d + i])
    return dU


@njit(cache=True)
def residual_max(pos, X, F, kt, fibers, L, EfAf, B, node_dof, g):
    """max |interior force| at pos, tether kt included (g is scratch, left holding the forces)."""
    g[:] = 0.0
    n = np.empty(3)
    for f in range(fibers.shape[0]):
        l, T, k = fiber_state(pos, fibers, L, EfAf, B, f, n)
        dp, dq = node_dof[fibers[f, 0]], node_dof[fibers[f, 1]]
        for i in range(3):
            if dq >= 0:
                g[dq + i] += T * n[i]
            if dp >= 0:
                g[dp + i] -= T * n[i]
    add_tether_gradient(pos, X, node_dof, F, kt, g)
    r = 0.0
    for i in range(len(g)):
        r = max(r, abs(g[i]))
    return r


@njit(cache=True)
def energy_change(pos, step, X, node_dof, fibers, L, EfAf, B, F, kt):
    """U(x + step) − U(x) summed fiber by fiber as ∫ T dl (3-point Gauss), so two large
    totals never cancel, with each Δl taken from the step itself,
    Δl = Δd·(2d + Δd)/(l₀ + l₁), not as l₁ − l₀; plus the tethers' (stiffness kt) change;
    also Σ |ΔU_f| over the fibers for a round-off check."""
    dU = 0.0
    size = 0.0
    dd = np.empty(3)
    for f in range(fibers.shape[0]):
        p, q = fibers[f, 0], fibers[f, 1]
        dp, dq = node_dof[p], node_dof[q]
        for i in range(3):
            dd[i] = (step[dq + i] if dq >= 0 else 0.0) - (step[dp + i] if dp >= 0 else 0.0)
        if dd[0] == 0.0 and dd[1] == 0.0 and dd[2] == 0.0:
            continue  # its change is exactly 0; a curvature direction moves ~4 % of fibers
        l0sq = 0.0
        num = 0.0
        for i in range(3):
            d = pos[q, i] - pos[p, i]
            l0sq += d * d
            num += dd[i] * (2.0 * d + dd[i])
        l0 = math.sqrt(l0sq)
        l1 = math.sqrt(max(l0sq + num, 0.0))
        dl = num / (l0 + l1)
        acc = 0.0
        for s in range(3):
            acc += GAUSS_W[s] * tension((l0 + GAUSS_S[s] * dl) / L[f], EfAf, B)
        dU += dl * acc
        size += abs(dl * acc)
    dU += tether_energy_change(pos, step, X, node_dof, F, kt)
    return dU, size


@njit(cache=True)
def add_boundary_virial(x, node_dof, p, q, T, n, scale, out):
    """out += scale·Σ_b x_b ⊗ (±T n) over the boundary ends b of fiber p → q (n its unit
    direction): the fiber's share of τ = Σ_b x_b ⊗ f_b / a², tension positive."""
    for b, sign in ((p, -1.0), (q, 1.0)):
        if node_dof[b] < 0:
            for i in range(3):
                for j in range(3):
                    out[i, j] += scale * x[b, i] * sign * T * n[j]


@njit(cache=True)
def stress_change(pos, step, node_dof, fibers, state):
    """‖δ(Σ_b x_b ⊗ f_b)‖ predicted by the linearised interior step, and ‖Σ_b x_b ⊗ f_b‖
    (Frobenius; τ is these times 1/a²): how much the stress would still move.  ``state``:
    the fiber states at pos (``assemble``'s)."""
    df = np.empty(3)
    Kf = np.empty((3, 3))
    change = np.zeros((3, 3))
    total = np.zeros((3, 3))
    for f in range(fibers.shape[0]):
        p, q = fibers[f, 0], fibers[f, 1]
        dp, dq = node_dof[p], node_dof[q]
        if dp >= 0 and dq >= 0:
            continue
        l, T, k, n = state[f, 0], state[f, 1], state[f, 2], state[f, 3:]
        add_boundary_virial(pos, node_dof, p, q, T, n, 1.0, total)
        if dp < 0 and dq < 0:
            continue
        a, b = (p, q) if dp >= 0 else (q, p)  # a interior, b boundary
        da = node_dof[a]
        fiber_block(k, T, l, n, Kf)
        for r in range(3):
            df[r] = Kf[r, 0] * step[da] + Kf[r, 1] * step[da + 1] + Kf[r, 2] * step[da + 2]
        for i in range(3):
            for j in range(3):
                change[i, j] += pos[b, i] * df[j]
    return math.sqrt(np.sum(change * change)), math.sqrt(np.sum(total * total))


@njit(cache=True)
def strain_size(F):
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
def affine_increment(x_int, X, node_dof, F, F_last):
    for a in range(X.shape[0]):
        d = node_dof[a]
        if d >= 0:
            for i in range(3):
                for j in range(3):
                    x_int[d + i] += (F[i, j] - F_last[i, j]) * X[a, j]
