"""Sparse LDLᵀ of network Hessians against dense numpy: solves, what a solve returns
along zero modes, negative curvature, the multi-column solve against the single one, and
the kernel's shortcuts (a factorisation resumed where a definite attempt stopped, a
backward sweep from the last nonzero) against the full computations, bit for bit."""

import numpy as np
import pytest

from fenicsfiber.networks.library import generate
from fenicsfiber.networks.sparse_ldl import (factorise, factorise_from, resume_indefinite, solve, solve_columns,
                                             solve_upper, solve_upper_from, solve_upper_unit)
from fenicsfiber.networks.symbolic import analyse

from conftest import RANK_FREE

pytestmark = RANK_FREE


@pytest.fixture(scope="module", params=["delaunay", "growth"])
def pattern(request):
    """A Delaunay factor (about 80 rows updated by earlier nodes per node) and a growth one
    (about 9, most of a node's column skipped by each earlier node's update)."""
    network = generate(request.param, 1, 7)[0][0]
    return analyse(network)


def dense(pattern, vals):
    n = pattern.ndof
    A = np.zeros((n, n))
    for j in range(n):
        for t in range(pattern.colptr[j], pattern.colptr[j + 1]):
            A[pattern.rowidx[t], j] = vals[t]
    return A + np.tril(A, -1).T


def matrix_on_pattern(pattern, rng, shift):
    """Symmetric values on the factor's pattern (fill included), diagonal shifted."""
    vals = rng.standard_normal(len(pattern.rowidx))
    for j in range(pattern.ndof):
        vals[pattern.colptr[j]] = shift + abs(vals[pattern.colptr[j]])
    return vals


def factor(pattern, vals, allow_indefinite):
    L = vals.copy()
    signs = np.zeros(pattern.ndof)
    ok = factorise(pattern.colptr, pattern.rowidx, pattern.rowptr, pattern.rowcol, pattern.rowoff, L, signs, 1e-11,
                   allow_indefinite)
    return ok, L, signs


def test_positive_definite_solve_matches_dense(pattern):
    rng = np.random.default_rng(0)
    vals = matrix_on_pattern(pattern, rng, shift=80.0)
    A = dense(pattern, vals)
    assert np.linalg.eigvalsh(A).min() > 0
    ok, L, signs = factor(pattern, vals, False)
    assert ok and np.all(signs == 1.0)
    b = rng.standard_normal(pattern.ndof)
    x = b.copy()
    solve(pattern.colptr, pattern.rowidx, L, signs, x)
    assert np.allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)


def test_indefinite_factor_solves_and_gives_negative_curvature(pattern):
    rng = np.random.default_rng(1)
    vals = matrix_on_pattern(pattern, rng, shift=2.0)
    A = dense(pattern, vals)
    assert np.linalg.eigvalsh(A).min() < 0
    ok, _, _ = factor(pattern, vals, False)
    assert not ok  # refused without allow_indefinite
    ok, L, signs = factor(pattern, vals, True)
    assert ok and np.any(signs < 0)
    b = rng.standard_normal(pattern.ndof)
    x = b.copy()
    solve(pattern.colptr, pattern.rowidx, L, signs, x)
    assert np.allclose(A @ x, b, rtol=1e-8, atol=1e-8)
    j = int(np.flatnonzero(signs < 0)[0])
    d = np.zeros(pattern.ndof)
    d[j] = 1.0
    solve_upper(pattern.colptr, pattern.rowidx, L, signs, d)
    assert d @ A @ d == pytest.approx(-1.0, rel=1e-8)


def test_zero_mode_is_left_out_of_the_solve(pattern):
    # a rank-deficient PSD matrix: the dropped pivot gives a zero component there
    rng = np.random.default_rng(2)
    vals = matrix_on_pattern(pattern, rng, shift=80.0)
    A = dense(pattern, vals)
    # zero the first column and row of the elimination order: an exact zero-energy dof
    for j in range(pattern.ndof):
        for t in range(pattern.colptr[j], pattern.colptr[j + 1]):
            if j == 0 or pattern.rowidx[t] == 0:
                vals[t] = 0.0
    A = dense(pattern, vals)
    ok, L, signs = factor(pattern, vals, False)
    assert ok and signs[0] == 0.0 and np.all(signs[1:] == 1.0)
    b = rng.standard_normal(pattern.ndof)
    x = b.copy()
    solve(pattern.colptr, pattern.rowidx, L, signs, x)
    assert x[0] == 0.0
    assert np.allclose(x, np.linalg.pinv(A) @ b, rtol=1e-9, atol=1e-11)


def test_null_vector_off_the_coordinates_gives_a_solution_not_the_minimum_norm_one(pattern):
    """A = P M P with P = I − v vᵀ, v a unit null vector spread over the first node's three
    dofs (so A keeps the node-by-node pattern): the factor drops one pivot; a solve of a
    consistent b returns a solution of A x = b with (L̃ᵀ x)_j = 0 at the dropped pivot j,
    which differs from the minimum-norm pinv(A) b along v alone."""
    rng = np.random.default_rng(5)
    M = dense(pattern, matrix_on_pattern(pattern, rng, shift=80.0))
    v = np.zeros(pattern.ndof)
    v[:3] = rng.standard_normal(3)
    v /= np.linalg.norm(v)
    P = np.eye(pattern.ndof) - np.outer(v, v)
    A = P @ M @ P
    vals = np.array([A[pattern.rowidx[t], j] for j in range(pattern.ndof)
                     for t in range(pattern.colptr[j], pattern.colptr[j + 1])])
    assert np.allclose(dense(pattern, vals), A, atol=1e-12)  # A lies on the pattern
    ok, L, signs = factor(pattern, vals, False)
    dropped = np.flatnonzero(signs == 0.0)
    assert ok and len(dropped) == 1 and dropped[0] < 3
    b = A @ rng.standard_normal(pattern.ndof)  # in the range of A
    x = b.copy()
    solve(pattern.colptr, pattern.rowidx, L, signs, x)
    assert np.allclose(A @ x, b, atol=1e-9 * np.abs(b).max())
    minimum_norm = np.linalg.pinv(A) @ b
    difference = x - minimum_norm
    assert abs(v @ x) > 1e-3 * np.linalg.norm(x)  # not the minimum-norm solution ...
    assert np.allclose(difference, (v @ difference) * v, atol=1e-9 * np.abs(x).max())  # ... but off it along v only


@pytest.mark.parametrize("shift", [80.0, 2.0])
def test_solve_columns_equals_column_by_column(pattern, shift):
    rng = np.random.default_rng(3)
    vals = matrix_on_pattern(pattern, rng, shift)
    ok, L, signs = factor(pattern, vals, True)
    signs[5] = 0.0  # a dropped pivot, as a floppy mode gives
    B = rng.standard_normal((pattern.ndof, 9))
    expected = B.copy()
    for c in range(9):
        column = expected[:, c].copy()
        solve(pattern.colptr, pattern.rowidx, L, signs, column)
        expected[:, c] = column
    solve_columns(pattern.colptr, pattern.rowidx, L, signs, B)
    assert np.abs(B - expected).max() <= 1e-11 * np.abs(expected).max()


def test_indefinite_factorisation_resumed_where_the_definite_attempt_stopped_is_the_same(pattern):
    """The kernel first tries a definite factorisation, which stops at the first negative
    pivot; continuing it from that node must give the indefinite factor of A exactly as
    one from the start would (the Newton path, and so the floppy networks' branch, must not
    change)."""
    rng = np.random.default_rng(7)
    pattern_nodes = pattern.ndof // 3
    for trial in range(20):
        vals = matrix_on_pattern(pattern, rng, shift=4.0)
        # one strongly negative diagonal in a late node: the attempt gets past many nodes
        late = 3 * int(rng.integers(pattern_nodes // 2, pattern_nodes))
        vals[pattern.colptr[late]] = -50.0
        args = (pattern.colptr, pattern.rowidx, pattern.rowptr, pattern.rowcol, pattern.rowoff)
        attempt, signs = vals.copy(), np.zeros(pattern.ndof)
        stopped = factorise_from(*args, attempt, signs, 1e-11, False, 0)
        assert 0 < stopped <= late and stopped % 3 == 0
        resume_indefinite(*args, attempt, vals, signs, 1e-11, stopped)
        ok, fresh, fresh_signs = factor(pattern, vals, True)
        assert ok and np.array_equal(attempt, fresh) and np.array_equal(signs, fresh_signs)
        assert np.any(fresh_signs < 0)


def test_backward_sweep_from_the_last_nonzero_equals_the_full_sweep(pattern):
    rng = np.random.default_rng(8)
    vals = matrix_on_pattern(pattern, rng, shift=2.0)
    ok, L, signs = factor(pattern, vals, True)
    signs[4] = 0.0  # a dropped pivot
    negative = np.flatnonzero(signs < 0)
    assert ok and len(negative) > 3
    for j in list(negative) + [0, 1, 2, pattern.ndof - 1]:
        full, short, unit = np.zeros(pattern.ndof), np.zeros(pattern.ndof), np.zeros(pattern.ndof)
        full[j] = short[j] = unit[j] = 1.0
        solve_upper(pattern.colptr, pattern.rowidx, L, signs, full)
        solve_upper_from(pattern.colptr, pattern.rowidx, L, signs, short, j)
        solve_upper_unit(pattern.colptr, pattern.rowidx, L, signs, unit, j)
        assert np.array_equal(full, short) and np.array_equal(full, unit) and np.any(full != 0.0)
    # the subtree sweep also holds for b = e_j when later pivots are dropped or negative
    rng2 = np.random.default_rng(9)
    for j in rng2.integers(0, pattern.ndof, 20):
        full, unit = np.zeros(pattern.ndof), np.zeros(pattern.ndof)
        full[j] = unit[j] = 1.0
        solve_upper(pattern.colptr, pattern.rowidx, L, signs, full)
        solve_upper_unit(pattern.colptr, pattern.rowidx, L, signs, unit, int(j))
        assert np.array_equal(full, unit)
