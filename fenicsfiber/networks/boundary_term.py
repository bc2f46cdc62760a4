"""The boundary term of volume averaging at a network (docs/model.md §3, "The boundary
term"), from the boundary forces summed face by face.  Plain numpy, no DOLFINx.

The macro balance of the volume-averaged stress over an RVE of volume v whose boundary
moves with the displacement u is div σ = Q, with::

    Q_i = (1/v) ∮ (s_ij − σ_ij) u_k,j n_k dS.

Our RVE boundary moves affinely (x_b = F X_b), so u_k,j = h_kj = (I − F⁻¹)_kj is
constant over it and the σ part vanishes (∮ n dS = 0).  The boundary fibers carry
s_ij dS = f_i n_j at each boundary node (the lineage's discrete form: the traction
f the node's fibers put through the face), so::

    J Q_i = (1/a³) Σ_m w_m S_im,   w_m = n_m · h · n_m,   n_m = F⁻ᵀ e_m / |F⁻ᵀ e_m|,

with S_im the total force on the faces ±m (``condensation.stress_and_tangent``'s
``face``) and a the RVE side (µm).  J Q is the term per reference volume, what the
total-Lagrangian residual integrates (kPa/µm = nN/µm³).
"""

from __future__ import annotations

import numpy as np


def normal_strains(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """w (points, 3): n_m · (I − F⁻¹) · n_m for the deformed normals n_m of the faces ±m,
    and dw_m/dF_kl (points, 3, 3, 3) at [:, m, k, l]."""
    A = np.linalg.inv(F)
    w = np.empty(F.shape[:1] + (3,))
    dw = np.empty(F.shape[:1] + (3, 3, 3))
    sym = A + np.swapaxes(A, 1, 2)
    for m in range(3):
        g = A[:, m, :]  # F⁻ᵀ e_m
        Ag = np.einsum("npq,nq->np", A, g)
        Atg = np.einsum("nqp,nq->np", A, g)
        num = np.einsum("np,np->n", g, Ag)
        den = np.einsum("np,np->n", g, g)
        w[:, m] = 1.0 - num / den
        # dA_pq/dF_kl = −A_pk A_lq, so dg_p/dF_kl = −A_mk A_lp
        A_m = A[:, m, :]  # A_mk
        d_num = (-np.einsum("nk,nl->nkl", A_m, np.einsum("nlp,np->nl", A, np.einsum("npq,nq->np", sym, g)))
                 - np.einsum("nk,nl->nkl", Atg, Ag))
        d_den = -2.0 * np.einsum("nk,nl->nkl", A_m, Ag)
        dw[:, m] = -(d_num * den[:, None, None] - num[:, None, None] * d_den) / den[:, None, None] ** 2
    return w, dw


def boundary_term(face: np.ndarray, dface: np.ndarray | None, F: np.ndarray,
                  inv_a3: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """J Q (points, 3; kPa/µm) and, where ``dface`` is given, d(J Q)/dF (points, 3, 3, 3 at
    [:, i, k, l]), from the face forces ``face`` (points, 9 at 3 i + m; nN), their
    derivative ``dface`` (points, 81 at 27 i + 9 m + 3 k + l), F and 1/a³ per point."""
    n = len(F)
    S = face.reshape(n, 3, 3)
    w, dw = normal_strains(F)
    q = inv_a3[:, None] * np.einsum("nim,nm->ni", S, w)
    if dface is None:
        return q, None
    dS = dface.reshape(n, 3, 3, 3, 3)
    dq = inv_a3[:, None, None, None] * (np.einsum("nm,nimkl->nikl", w, dS) + np.einsum("nim,nmkl->nikl", S, dw))
    return q, dq
