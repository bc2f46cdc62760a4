"""Stress and consistent tangent of a network at equilibrium, by static condensation.

τ is the boundary virial Σ_b x_b ⊗ f_b / a² over the fibers that touch a boundary node
(interior forces vanish at equilibrium).  Its derivative along F has a direct part (the
boundary nodes move as F X) and one through the interior nodes, which follow F by
K dx_int/dF = R, R the change of the interior nodes' forces as the boundary nodes move
with F (the stiffness of the fibers between interior and boundary nodes, plus the
tethers' anchors, which move as F X too): one multi-column solve with the factor the
solver already has.  Tested through
solve_network: tangents against finite differences of re-solved stresses
(tests/test_network_model.py, tests/test_network_solver.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fenicsfiber.networks.energy_terms import add_boundary_virial, fiber_block
from fenicsfiber.networks.sparse_ldl import solve_columns


@njit(cache=True)
def face_axis(X, b):
    """The axis m of the cube face (±m) that boundary node b lies on, or beyond which it
    lies furthest: the largest |X_m| (the first on a tie)."""
    m = 0
    for k in (1, 2):
        if abs(X[b, k]) > abs(X[b, m]):
            m = k
    return m


@njit(cache=True)
def stress_and_tangent(pos, X, node_dof, fibers, state, inv_a2, kt, colptr, rowidx, Lv, signs,
                       tau, dtau, face, dface, sens, want_tangent, want_sensitivity):
    """Write τ (into ``tau``, 3×3) at the equilibrium ``pos``; on request dτ/dF (``dtau``,
    81 entries, index 27 i + 9 j + 3 k + l for dτ_ij/dF_kl) and dx_int/dF (``sens``,
    ndof × 9), from the LDLᵀ factor (colptr, rowidx, Lv, signs) of the interior Hessian
    and the fiber states at ``pos`` (``energy_terms.assemble``'s ``state``).

    Where ``face`` has 9 entries (else 0: not asked), face[3 i + m] = Σ f_i over the
    boundary nodes on the faces ±m (nN, f the force on the network there, as in τ), and
    with the tangent dface[27 i + 9 m + 3 k + l] its derivative along F_kl."""
    ndof = len(colptr) - 1
    tau[:, :] = 0.0
    faces = len(face) > 0
    if faces:
        face[:] = 0.0
    M = np.zeros((3, 3))  # Σ_b X_b ⊗ f_b
    need_z = want_tangent or want_sensitivity
    R = np.zeros((ndof, 9)) if need_z else np.zeros((0, 9))
    Kf = np.empty((3, 3))
    for f in range(fibers.shape[0]):
        p, q = fibers[f, 0], fibers[f, 1]
        dp, dq = node_dof[p], node_dof[q]
        if dp >= 0 and dq >= 0:
            continue
        l, T, k, n = state[f, 0], state[f, 1], state[f, 2], state[f, 3:]
        add_boundary_virial(pos, node_dof, p, q, T, n, inv_a2, tau)
        add_boundary_virial(X, node_dof, p, q, T, n, 1.0, M)
        if faces:
            for b, sign in ((p, -1.0), (q, 1.0)):
                if node_dof[b] < 0:
                    m = face_axis(X, b)
                    for i in range(3):
                        face[3 * i + m] += sign * T * n[i]
        if need_z and (dp >= 0 or dq >= 0):
            fiber_block(k, T, l, n, Kf)
            a, b = (p, q) if dp >= 0 else (q, p)  # a interior, b boundary
            da = node_dof[a]
            for r in range(3):
                for kk in range(3):
                    for ll in range(3):
                        R[da + r, 3 * kk + ll] += Kf[r, kk] * X[b, ll]
    if not need_z:
        return
    if kt != 0.0:  # the tethers' anchors F X move with F too
        for a in range(X.shape[0]):
            d = node_dof[a]
            if d >= 0:
                for r in range(3):
                    for ll in range(3):
                        R[d + r, 3 * r + ll] += kt * X[a, ll]
    Z = R  # solved in place: Z = K⁻¹ R = dx_int/dF
    solve_columns(colptr, rowidx, Lv, signs, Z)
    if want_sensitivity:
        for i in range(ndof):
            for c in range(9):
                sens[i, c] = Z[i, c]
    if not want_tangent:
        return
    dtau[:] = 0.0
    faces = faces and len(dface) > 0
    if faces:
        dface[:] = 0.0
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
        l, T, k, n = state[f, 0], state[f, 1], state[f, 2], state[f, 3:]
        fiber_block(k, T, l, n, Kf)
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
                    if faces:
                        dface[27 * j + 9 * face_axis(X, a) + c] += s
