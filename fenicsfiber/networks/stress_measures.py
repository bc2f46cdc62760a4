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
    """The positive semidefinite part of dP/dF (n, 3, 3, 3, 3) as a 9 × 9 operator: its
    major-symmetric part with the negative eigenvalues set to zero."""
    A = np.asarray(dP, float).reshape(-1, 9, 9)
    values, vectors = np.linalg.eigh(0.5 * (A + np.swapaxes(A, 1, 2)))
    return np.einsum("nij,nj,nkj->nik", vectors, np.maximum(values, 0.0), vectors).reshape(np.shape(dP))


def cauchy_tangent(tau, dtau, F):
    """dσ/dF for σ = τ / J:  dσ/dF = (dτ/dF − τ ⊗ F⁻ᵀ) / J."""
    J = np.linalg.det(F)
    Finv_T = np.swapaxes(np.linalg.inv(F), -1, -2)
    return (dtau - np.einsum("nij,nkl->nijkl", tau, Finv_T)) / J[:, None, None, None, None]
