"""Sparse LDLᵀ (left-looking, lower CSC, diagonal first) for network Hessians, in numba.

A = L̃ S L̃ᵀ with S = diag(±1) and 0 for dropped pivots: a zero pivot (a floppy mode)
drops its column.  A solve then returns x = L̃⁻ᵀ S⁺ L̃⁻¹ b, a generalised inverse: for b
in the range of A a solution of A x = b, the one with (L̃ᵀ x)_j = 0 at every dropped
pivot j.  It is the minimum-norm (pseudo-inverse) solution only when the null vectors
are coordinate directions of the elimination order; otherwise it differs from it along
the null space (tests/test_sparse_ldl.py), which is harmless for Newton steps: moving
along an exact zero-energy mode changes neither the energy nor the stress.
The pattern (fill included) comes from ``symbolic.analyse``.
"""

import math

import numpy as np
from numba import njit


@njit(cache=True)
def factorise(colptr, rowidx, rowptr, rowcol, rowoff, vals, signs, drop_tol, allow_indefinite):
    """In place, A = L̃ S L̃ᵀ (lower CSC, diagonal first, left-looking), S = diag(signs) with
    ±1 pivots and 0 for dropped (zero, ≤ drop_tol·|A_jj|) ones.  Returns False at a
    negative pivot unless ``allow_indefinite``."""
    return factorise_from(colptr, rowidx, rowptr, rowcol, rowoff, vals, signs, drop_tol, allow_indefinite, 0) < 0


@njit(cache=True)
def resume_indefinite(colptr, rowidx, rowptr, rowcol, rowoff, vals, A, signs, drop_tol, node):
    """After ``factorise_from`` stopped at a negative pivot in ``node`` (its first dof), the
    indefinite factorisation of the same A, bit for bit as from the start: left-looking,
    the columns before ``node`` are final and the later ones still hold A, so only the
    node's own (partly updated) columns are restored from A."""
    for t in range(colptr[node], colptr[node + 3]):
        vals[t] = A[t]
    factorise_from(colptr, rowidx, rowptr, rowcol, rowoff, vals, signs, drop_tol, True, node)


@njit(cache=True)
def factorise_from(colptr, rowidx, rowptr, rowcol, rowoff, vals, signs, drop_tol, allow_indefinite, first):
    """``factorise`` from node ``first`` (its first dof) on, the columns before it already
    factorised: −1 when done, or the first dof of the node whose negative pivot stopped
    it (not ``allow_indefinite``; that node's columns are then left partly updated).

    Node by node: the pattern (``symbolic.analyse``) gives a node's three columns the same
    rows below its diagonal block, so each earlier node updates all three at once, nine
    multiply-adds per index and three loads (the scalar column-by-column version, one
    index and one load per multiply-add, was 2.0× slower on Delaunay factors, 1.3× on
    growth ones).  The updates go straight into the node's columns, each row found by
    walking the node's sorted row list (an earlier node's rows below J are a subset of
    J's: eliminating it made them a clique), not through a dense scatter column: growth
    factors have about 9 updated rows per node, and scattering, gathering and zeroing the
    whole column cost more than the updates (measured on 8 library networks per type under
    shear: 1.41–1.48× faster on growth factors, 1.01–1.14× on Delaunay ones, every value
    the same)."""
    ndof = len(colptr) - 1
    for J in range(first, ndof, 3):
        p0, p1, p2 = colptr[J], colptr[J + 1], colptr[J + 2]
        diagonal = (abs(vals[p0]), abs(vals[p1]), abs(vals[p2]))  # A's: the drop scale
        # earlier nodes K: row J's list holds their columns 3K, 3K+1, 3K+2 in a row
        for t in range(rowptr[J], rowptr[J + 1], 3):
            o0, o1, o2 = rowoff[t], rowoff[t + 1], rowoff[t + 2]
            s0, s1, s2 = signs[rowcol[t]], signs[rowcol[t + 1]], signs[rowcol[t + 2]]
            # l[c][c'] = L[J + c', K + c]·s: the block's rows of K's three columns
            a00, a01, a02 = vals[o0] * s0, vals[o0 + 1] * s0, vals[o0 + 2] * s0
            a10, a11, a12 = vals[o1] * s1, vals[o1 + 1] * s1, vals[o1 + 2] * s1
            a20, a21, a22 = vals[o2] * s2, vals[o2 + 1] * s2, vals[o2 + 2] * s2
            # rows J, J + 1, J + 2: the block's lower triangle
            v0, v1, v2 = vals[o0], vals[o1], vals[o2]
            vals[p0] -= v0 * a00 + v1 * a10 + v2 * a20
            v0, v1, v2 = vals[o0 + 1], vals[o1 + 1], vals[o2 + 1]
            vals[p0 + 1] -= v0 * a00 + v1 * a10 + v2 * a20
            vals[p1] -= v0 * a01 + v1 * a11 + v2 * a21
            v0, v1, v2 = vals[o0 + 2], vals[o1 + 2], vals[o2 + 2]
            vals[p0 + 2] -= v0 * a00 + v1 * a10 + v2 * a20
            vals[p1 + 1] -= v0 * a01 + v1 * a11 + v2 * a21
            vals[p2] -= v0 * a02 + v1 * a12 + v2 * a22
            # the rows below the block, at the same offset past it in all three columns
            at = p0 + 3
            for i in range(3, colptr[rowcol[t] + 1] - o0):
                r = rowidx[o0 + i]
                while rowidx[at] != r:
                    at += 1
                below = at - p0 - 3
                v0, v1, v2 = vals[o0 + i], vals[o1 + i], vals[o2 + i]
                vals[at] -= v0 * a00 + v1 * a10 + v2 * a20
                vals[p1 + 2 + below] -= v0 * a01 + v1 * a11 + v2 * a21
                vals[p2 + 1 + below] -= v0 * a02 + v1 * a12 + v2 * a22
        # the block's own three columns, one after the other
        for c in range(3):
            j = J + c
            start, stop = colptr[j], colptr[j + 1]
            for c0 in range(c):  # updates by the block's earlier columns
                k = J + c0
                first_k = colptr[k] + c - c0  # row j of column k; its later rows match column j's
                ljk = vals[first_k] * signs[k]
                if ljk != 0.0:
                    shift = start - first_k
                    for t in range(first_k, colptr[k + 1]):
                        vals[t + shift] -= vals[t] * ljk
            d = vals[start]
            scale = drop_tol * diagonal[c] + 1e-300
            if d < -scale and not allow_indefinite:
                return J
            if abs(d) <= scale:
                signs[j] = 0.0
                for t in range(start, stop):
                    vals[t] = 0.0
            else:
                signs[j] = 1.0 if d > 0.0 else -1.0
                root = math.sqrt(abs(d))
                vals[start] = root
                for t in range(start + 1, stop):
                    vals[t] = vals[t] / (root * signs[j])
    return -1


@njit(cache=True)
def solve(colptr, rowidx, vals, signs, b):
    """b ← L̃⁻ᵀ S⁺ L̃⁻¹ b: for b in the range of A, a solution of A x = b with (L̃ᵀ x)_j = 0
    at the dropped pivots j (not in general the minimum-norm one; see the module docstring).

    Node by node, like ``factorise``: a node's three columns share their rows below the
    diagonal block, so one pass over those rows serves all three (forward: one scatter of
    three products; backward: three independent sums instead of one dependent chain)."""
    ndof = len(colptr) - 1
    for J in range(0, ndof, 3):
        c0, c1, c2 = colptr[J], colptr[J + 1], colptr[J + 2]
        b0 = 0.0 if signs[J] == 0.0 else b[J] / vals[c0]
        b1 = 0.0 if signs[J + 1] == 0.0 else (b[J + 1] - vals[c0 + 1] * b0) / vals[c1]
        b2 = 0.0 if signs[J + 2] == 0.0 else (b[J + 2] - vals[c0 + 2] * b0 - vals[c1 + 1] * b1) / vals[c2]
        b[J], b[J + 1], b[J + 2] = b0, b1, b2
        for i in range(colptr[J + 1] - c0 - 3):
            b[rowidx[c0 + 3 + i]] -= vals[c0 + 3 + i] * b0 + vals[c1 + 2 + i] * b1 + vals[c2 + 1 + i] * b2
    for j in range(ndof):
        b[j] *= signs[j]
    solve_upper(colptr, rowidx, vals, signs, b)


@njit(cache=True)
def solve_upper(colptr, rowidx, vals, signs, b):
    """b ← L̃⁻ᵀ b (dropped pivots giving zero components): with b = e_j for a negative
    pivot j, d = L̃⁻ᵀ e_j has dᵀ A d = −1, a direction of negative curvature."""
    solve_upper_from(colptr, rowidx, vals, signs, b, len(colptr) - 2, False)


@njit(cache=True)
def solve_upper_unit(colptr, rowidx, vals, signs, b, j):
    """``solve_upper`` for b = e_j (b must hold it): L̃⁻ᵀ e_j is nonzero only on the
    elimination subtree of j's node (the curvature directions of a growth run are nonzero
    at 3.9 % of the dofs on average), so the sweep starts at j's node and skips every
    node outside that subtree.  A node is inside when its
    parent, the first node below its diagonal block, is; the others' components stay
    exactly zero, as the full sweep leaves them."""
    solve_upper_from(colptr, rowidx, vals, signs, b, j, True)


@njit(cache=True)
def solve_upper_from(colptr, rowidx, vals, signs, b, last, unit=False):
    """``solve_upper`` for a b that is zero past dof ``last``: the components past it stay
    exactly zero, so the backward sweep starts at last's node; with ``unit`` (b = e_last)
    it also skips the nodes outside last's elimination subtree."""
    top = last - last % 3
    inside = np.zeros(top // 3 + 1, np.bool_) if unit else np.zeros(0, np.bool_)
    for J in range(top, -1, -3):
        c0, c1, c2 = colptr[J], colptr[J + 1], colptr[J + 2]
        if unit and J < top:
            if c1 - c0 == 3:
                continue  # a root of the elimination forest other than top's: outside
            parent = rowidx[c0 + 3] // 3
            if parent > top // 3 or not inside[parent]:
                continue  # its parent is outside, so is it
        if unit:
            inside[J // 3] = True
        s0, s1, s2 = b[J], b[J + 1], b[J + 2]
        for i in range(colptr[J + 1] - c0 - 3):
            x = b[rowidx[c0 + 3 + i]]
            s0 -= vals[c0 + 3 + i] * x
            s1 -= vals[c1 + 2 + i] * x
            s2 -= vals[c2 + 1 + i] * x
        x2 = 0.0 if signs[J + 2] == 0.0 else s2 / vals[c2]
        x1 = 0.0 if signs[J + 1] == 0.0 else (s1 - vals[c1 + 1] * x2) / vals[c1]
        x0 = 0.0 if signs[J] == 0.0 else (s0 - vals[c0 + 1] * x1 - vals[c0 + 2] * x2) / vals[c0]
        b[J], b[J + 1], b[J + 2] = x0, x1, x2


@njit(cache=True)
def solve_columns(colptr, rowidx, vals, signs, b):
    """``solve`` for every column of b (ndof, m) at once: the m right-hand sides share each
    factor entry's load and index, and their independent updates overlap, where m
    single solves are bound by the latency of one dependent chain (measured 3–5× faster
    for the 9 columns of dx/dF)."""
    ndof, m = b.shape
    for j in range(ndof):
        if signs[j] == 0.0:
            for c in range(m):
                b[j, c] = 0.0
            continue
        d = vals[colptr[j]]
        for c in range(m):
            b[j, c] /= d
        for t in range(colptr[j] + 1, colptr[j + 1]):
            r, v = rowidx[t], vals[t]
            for c in range(m):
                b[r, c] -= v * b[j, c]
    for j in range(ndof - 1, -1, -1):
        if signs[j] == 0.0:
            for c in range(m):
                b[j, c] = 0.0
            continue
        s = signs[j]
        for c in range(m):
            b[j, c] *= s
        for t in range(colptr[j] + 1, colptr[j + 1]):
            r, v = rowidx[t], vals[t]
            for c in range(m):
                b[j, c] -= v * b[r, c]
        d = vals[colptr[j]]
        for c in range(m):
            b[j, c] /= d
