"""Thickness-sweep measures (docs/model.md §4): u_max(h) = u_inf h / (h + h_crit), K_eff ratios."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares


def saturation_curve(h, u_inf, h_crit):
    return u_inf * h / (h + h_crit)


def fit_saturation(thickness, u_max) -> dict:
    """Least-squares u_inf (µm) and h_crit (µm); needs at least two thicknesses."""
    h, u = np.asarray(thickness, float), np.asarray(u_max, float)
    if len(h) < 2:
        raise ValueError("the u_inf/h_crit fit needs at least two thicknesses")
    fit = least_squares(lambda p: saturation_curve(h, *p) - u, x0=(u.max(), h.min()),
                        bounds=([0.0, 0.0], [np.inf, np.inf]), xtol=1e-14, ftol=1e-14, gtol=1e-14)
    u_inf, h_crit = fit.x
    residual = u - saturation_curve(h, u_inf, h_crit)
    return {"u_inf_um": float(u_inf), "h_crit_um": float(h_crit), "rms_residual_um": float(np.sqrt(np.mean(residual**2)))}


def normalised(values, reference_index: int = 0):
    values = np.asarray(values, float)
    return values / values[reference_index]
