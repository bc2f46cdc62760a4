"""Sparse LDLᵀ (left-looking, lower CSC, diagonal first) for network Hessians, in numba.

A = L̃ S L̃ᵀ with S = diag(±1) and 0 for dropped pivots: a zero pivot (a floppy mode)
drops its column, so solves are minimum-norm along exact zero-energy directions.
The pattern (fill included) comes from ``symbolic.analyse``.
"""

import math

from numba import njit


@njit(cache=True)
def factorise(colptr, rowidx, rowptr, rowcol, rowoff, vals, work, signs, drop_tol, allow_indefinite):
    """In place, A = L̃ S L̃ᵀ (lower CSC, diagonal first, left-looking), S = diag(signs) with
    ±1 pivots and 0 for dropped (zero, ≤ drop_tol·|A_jj|) ones.  Returns False at a
    negative pivot unless ``allow_indefinite``."""
    ndof = len(colptr) - 1
    for j in range(ndof):
        start, stop = colptr[j], colptr[j + 1]
        diag0 = vals[start]
        for t in range(start, stop):
            work[rowidx[t]] = vals[t]
        for t in range(rowptr[j], rowptr[j + 1]):
            k, off = rowcol[t], rowoff[t]
            ljk = vals[off] * signs[k]
            if ljk == 0.0:
                continue
            for s in range(off, colptr[k + 1]):
                work[rowidx[s]] -= vals[s] * ljk
        d = work[j]
        scale = drop_tol * abs(diag0) + 1e-300
        if d < -scale and not allow_indefinite:
            for t in range(start, stop):
                work[rowidx[t]] = 0.0
            return False
        if abs(d) <= scale:
            signs[j] = 0.0
            for t in range(start, stop):
                vals[t] = 0.0
                work[rowidx[t]] = 0.0
            continue
        signs[j] = 1.0 if d > 0.0 else -1.0
        root = math.sqrt(abs(d))
        vals[start] = root
        work[j] = 0.0
        for t in range(start + 1, stop):
            vals[t] = work[rowidx[t]] / (root * signs[j])
            work[rowidx[t]] = 0.0
    return True


@njit(cache=True)
def solve(colptr, rowidx, vals, signs, b):
    """b ← (L̃ S L̃ᵀ)⁺ b, dropped pivots giving zero components (minimum-norm along them)."""
    ndof = len(colptr) - 1
    for j in range(ndof):
        if signs[j] == 0.0:
            b[j] = 0.0
            continue
        b[j] /= vals[colptr[j]]
        for t in range(colptr[j] + 1, colptr[j + 1]):
            b[rowidx[t]] -= vals[t] * b[j]
    for j in range(ndof):
        b[j] *= signs[j]
    solve_upper(colptr, rowidx, vals, signs, b)


@njit(cache=True)
def solve_upper(colptr, rowidx, vals, signs, b):
    """b ← L̃⁻ᵀ b (dropped pivots giving zero components): with b = e_j for a negative
    pivot j, d = L̃⁻ᵀ e_j has dᵀ A d = −1, a direction of negative curvature."""
    ndof = len(colptr) - 1
    for j in range(ndof - 1, -1, -1):
        if signs[j] == 0.0:
            b[j] = 0.0
            continue
        s = b[j]
        for t in range(colptr[j] + 1, colptr[j + 1]):
            s -= vals[t] * b[rowidx[t]]
        b[j] = s / vals[colptr[j]]
