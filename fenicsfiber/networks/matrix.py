"""The neo-Hookean matrix term and stress-measure conversions (plain numpy, kPa).

τ_nH = J σ_nH = G (B − I) + λ ln J I,  λ = 2Gν/(1 − 2ν)  (MODEL.md §3), with its
tangent dτ/dF, and the conversion of (τ, dτ/dF) to the first Piola–Kirchhoff stress
P = τ F⁻ᵀ and dP/dF that a displacement-based macro problem needs.
"""

from __future__ import annotations

import numpy as np


def neo_hookean_kirchhoff(F, G: float, nu: float):
    """τ (n, 3, 3) and dτ/dF (n, 3, 3, 3, 3) of the compressible neo-Hookean matrix."""
    F = np.asarray(F, float)
    lam = 2.0 * G * nu / (1.0 - 2.0 * nu)
    J = np.linalg.det(F)
    Finv = np.linalg.inv(F)
    eye = np.eye(3)
    tau = G * (F @ np.swapaxes(F, -1, -2) - eye) + lam * np.log(J)[:, None, None] * eye
    dtau = (G * (np.einsum("ik,njl->nijkl", eye, F) + np.einsum("nil,jk->nijkl", F, eye))
            + lam * np.einsum("ij,nlk->nijkl", eye, Finv))
    return tau, dtau


def first_piola(tau, dtau, F):
    """P = τ F⁻ᵀ and dP_iJ/dF_kL = dτ_im/dF_kL F⁻¹_Jm − τ_im F⁻¹_Jk F⁻¹_Lm."""
    Finv = np.linalg.inv(np.asarray(F, float))
    P = np.einsum("nim,nJm->niJ", tau, Finv)
    dP = (np.einsum("nimkl,nJm->niJkl", dtau, Finv)
          - np.einsum("nim,nJk,nlm->niJkl", tau, Finv, Finv))
    return P, dP


def cauchy_tangent(tau, dtau, F):
    """dσ/dF for σ = τ / J:  dσ/dF = (dτ/dF − τ ⊗ F⁻ᵀ) / J."""
    J = np.linalg.det(F)
    Finv_T = np.swapaxes(np.linalg.inv(F), -1, -2)
    return (dtau - np.einsum("nij,nkl->nijkl", tau, Finv_T)) / J[:, None, None, None, None]
