"""Stress-measure conversions (plain numpy, kPa): (τ, dτ/dF) of a microscale model to
the first Piola–Kirchhoff stress P = τ F⁻ᵀ and dP/dF that a displacement-based macro
problem needs, and to dσ/dF.  (The fiber model's neo-Hookean matrix term is the UFL
energy ``materials.NeoHookean``, integrated by the macro problem.)
"""

from __future__ import annotations

import numpy as np


def first_piola(tau, dtau, F):
    """P = τ F⁻ᵀ and dP_iJ/dF_kL = dτ_im/dF_kL F⁻¹_Jm − τ_im F⁻¹_Jk F⁻¹_Lm."""
    Finv = np.linalg.inv(np.asarray(F, float))
    P = np.einsum("nim,nJm->niJ", tau, Finv)
    dP = (np.einsum("nimkl,nJm->niJkl", dtau, Finv)
          - np.einsum("nim,nJk,nlm->niJkl", tau, Finv, Finv))
    return P, dP


def positive_part(dP):
    """dP/dF (n, 3, 3, 3, 3) as 9 × 9 operators, each whose major-symmetric part has a
    negative eigenvalue replaced by that part's positive semidefinite part (the negative
    eigenvalues set to zero); the others as they are."""
    A = np.array(dP, float).reshape(-1, 9, 9)
    values, vectors = np.linalg.eigh(0.5 * (A + np.swapaxes(A, 1, 2)))
    negative = values[:, 0] < 0.0
    A[negative] = np.einsum("nij,nj,nkj->nik", vectors[negative], np.maximum(values[negative], 0.0),
                            vectors[negative])
    return A.reshape(np.shape(dP))
