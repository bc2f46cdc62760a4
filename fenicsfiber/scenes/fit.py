"""Fit a material parameter to the shear target (docs/model.md §5), as the paper did.

Fiber models: the network stress is linear in Ef·Af (equilibrium positions do not
depend on it), so two simple-shear runs (Ef·Af = 1 and 2 nN) separate the network part
s(γ) from the matrix part m(γ); Ef·Af minimises the relative misfit
Σ ((Ef·Af s + m − τ)/τ)² at the target strains (or, as options, the absolute misfit, or
only strains up to a limit).  Each library draw (network seed) gives one value; a final
run at the mean value checks the curve.

Plug-in models (``model = "microscale"``): one of ``[microscale.parameters]``, of any
effect on the stress, minimises the same misfit by Brent's search on its logarithm
from the scene's value (a run per trial value).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from mpi4py import MPI

from fenicsfiber.analysis.paper import SHEAR_TARGET
from fenicsfiber.errors import ConvergenceError, SceneError
from fenicsfiber.io.tables import format_table, write_csv, write_json
from fenicsfiber.provenance import run_record
from fenicsfiber.scenes.runner import run_shear
from fenicsfiber.scenes.schema import SimpleShearLoading


def _fiber_curve(scene, EfAf, seed, comm):
    return _curve(dataclasses.replace(scene, fibers=dataclasses.replace(scene.fibers, EfAf=EfAf),
                                      network=dataclasses.replace(scene.network, seed=seed)), comm)


def _curve(scene, comm):
    """τ (Pa) on the scene's nominal strain grid (cut-backs add steps in between)."""
    quiet = dataclasses.replace(scene.outputs, metrics=False, pictures=False, xdmf=False, stress=False)
    result = run_shear(dataclasses.replace(scene, outputs=quiet), comm, progress=False)
    grid = np.linspace(0.0, scene.loading.max_shear_strain, scene.loading.steps + 1)
    return grid, np.interp(grid, result["shear_strain"], result["shear_stress_Pa"])


#: How the misfit at the target strains is weighted: relative (the paper's choice is not
#: stated; relative treats every strain alike) or absolute (the large strains dominate).
WEIGHTINGS = ("relative", "absolute")


def _weights(scene, weighting: str, max_strain: float | None,
             min_strain: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(target strains, target stresses (Pa), the misfit's weight at each) for a shear
    scene, the target points from ``min_strain`` to ``max_strain`` used; SceneError naming
    the option that is out of range."""
    if weighting not in WEIGHTINGS:
        raise SceneError(f"fit: weighting must be one of {WEIGHTINGS}, got {weighting!r}")
    gamma_t, tau_t = np.array(SHEAR_TARGET).T
    if max_strain is not None and not (gamma_t.min() <= max_strain):
        raise SceneError(f"fit: max_strain must be >= {gamma_t.min()} (the first target strain), got {max_strain}")
    if min_strain is not None and not (min_strain <= gamma_t.max()):
        raise SceneError(f"fit: min_strain must be <= {gamma_t.max()} (the last target strain), got {min_strain}")
    if min_strain is not None and max_strain is not None and not min_strain <= max_strain:
        raise SceneError(f"fit: min_strain ({min_strain}) must be <= max_strain ({max_strain})")
    if scene.loading.max_shear_strain < gamma_t.max() - 1e-12:
        raise SceneError(f"fit: loading.max_shear_strain must reach {gamma_t.max()}")
    used = ((gamma_t <= (gamma_t.max() if max_strain is None else max_strain) + 1e-12)
            & (gamma_t >= (gamma_t.min() if min_strain is None else min_strain) - 1e-12))
    return gamma_t, tau_t, np.where(used, 1.0 / tau_t**2 if weighting == "relative" else 1.0, 0.0)


def fit_fiber_stiffness(scene, draws: int = 3, comm=MPI.COMM_WORLD, weighting: str = "relative",
                        max_strain: float | None = None, min_strain: float | None = None) -> dict:
    """Ef·Af (nN) of ``scene`` fitted to the target points from ``min_strain`` to
    ``max_strain`` (default all, 0.1 ≤ γ ≤ 0.5) with the given ``weighting``; the whole curve
    is reported."""
    if scene.fibers is None or not isinstance(scene.loading, SimpleShearLoading):
        raise SceneError("fit needs a fiber model (growth/delaunay) with loading.type = 'simple_shear'")
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise SceneError(f"fit: draws must be an integer >= 1, got {draws!r}")
    gamma_t, tau_t, w = _weights(scene, weighting, max_strain, min_strain)
    best = lambda s, m: float(np.sum(w * s * (tau_t - m)) / np.sum(w * s * s))
    values, parts = [], []
    for draw in range(draws):
        seed = scene.network.seed + draw
        g, one = _fiber_curve(scene, 1.0, seed, comm)
        _, two = _fiber_curve(scene, 2.0, seed, comm)
        parts.append((np.interp(gamma_t, g, two - one), np.interp(gamma_t, g, 2 * one - two)))
        values.append(best(*parts[-1]))
    # the library-average curve decides Ef·Af; the draws give its spread
    EfAf = best(np.mean([p[0] for p in parts], axis=0), np.mean([p[1] for p in parts], axis=0))
    curves = [_fiber_curve(scene, EfAf, scene.network.seed + draw, comm) for draw in range(draws)]
    g = curves[0][0]
    tau = np.mean([c[1] for c in curves], axis=0)
    result = {"scene": scene.name, "model": scene.model, "label": f"{scene.model} (Ef·Af = {EfAf:.3g} nN)",
              "B": scene.fibers.B, "EfAf_nN": EfAf, "EfAf_sd_nN": float(np.std(values)), "EfAf_per_draw_nN": values}
    _finish(scene, result, g, tau, w, weighting, comm,
            f"Ef·Af = {EfAf:.4g} nN (per draw {np.mean(values):.4g} ± {np.std(values):.2g}) over {draws} draw(s)")
    return result


def fit_plugin_parameter(scene, parameter: str | None, comm=MPI.COMM_WORLD, weighting: str = "relative",
                         max_strain: float | None = None, min_strain: float | None = None) -> dict:
    """``microscale.parameters[parameter]`` of a plug-in shear scene fitted to the target
    points up to ``max_strain`` (as ``fit_fiber_stiffness``), by Brent's search on its
    logarithm, bracketed from the scene's value (> 0) by ×/÷ e^0.5 and widened downhill
    as needed; the value, the trial runs and the whole curve are reported."""
    if scene.microscale is None or not isinstance(scene.loading, SimpleShearLoading):
        raise SceneError("fit --parameter needs a plug-in model (model = 'microscale') with "
                         "loading.type = 'simple_shear'")
    known = scene.microscale.parameters
    if parameter not in known:
        raise SceneError(f"fit: --parameter must name one of the scene's microscale.parameters {sorted(known)}, "
                         f"got {parameter!r}")
    start = known[parameter]
    if isinstance(start, bool) or not isinstance(start, (int, float)) or not start > 0:
        raise SceneError(f"fit: microscale.parameters.{parameter} (the search's start) must be a number > 0, "
                         f"got {start!r}")
    gamma_t, tau_t, w = _weights(scene, weighting, max_strain, min_strain)
    trials = []

    def misfit(log_value: float) -> float:
        g, tau = _plugin_curve(scene, parameter, float(np.exp(log_value)), comm)
        trials.append((float(np.exp(log_value)), float(np.sum(w * (np.interp(gamma_t, g, tau) - tau_t) ** 2))))
        return trials[-1][1]  # the same on every rank: the reaction is summed over them

    from scipy.optimize import minimize_scalar

    x0 = float(np.log(start))
    found = minimize_scalar(misfit, bracket=(x0 - 0.5, x0 + 0.5), method="brent", options={"xtol": 1e-10})
    value = float(np.exp(found.x))
    g, tau = _plugin_curve(scene, parameter, value, comm)
    result = {"scene": scene.name, "model": scene.model, "label": f"{scene.name} ({parameter} = {value:.4g})",
              "parameter": parameter, "value": value, "start": float(start), "trial_runs": len(trials),
              "trials": trials}
    _finish(scene, result, g, tau, w, weighting, comm,
            f"microscale.parameters.{parameter} = {value:.6g} (from {start:g}, {len(trials)} trial runs)")
    return result


def _plugin_curve(scene, parameter: str, value: float, comm):
    spec = dataclasses.replace(scene.microscale, parameters={**scene.microscale.parameters, parameter: value})
    try:
        return _curve(dataclasses.replace(scene, microscale=spec), comm)
    except ConvergenceError as err:  # which trial value could not be sheared
        raise ConvergenceError(f"fit: the shear run at microscale.parameters.{parameter} = {value:.6g} failed: {err}",
                               err.last_converged_load) from None


def _finish(scene, result: dict, g, tau, w, weighting: str, comm, summary: str) -> None:
    """Add the curve at the fitted value and its misfit to ``result``; write
    ``<name>_fit/`` and print the table on rank 0."""
    gamma_t, tau_t = np.array(SHEAR_TARGET).T
    fitted = np.interp(gamma_t, g, tau)
    relative = (fitted - tau_t) / tau_t
    result.update({
        "weighting": weighting, "fitted_up_to_strain": float(gamma_t[w > 0].max()),
        "fitted_from_strain": float(gamma_t[w > 0].min()),
        "target_strain": gamma_t.tolist(), "target_stress_Pa": tau_t.tolist(),
        "fitted_stress_Pa": fitted.tolist(), "relative_error": relative.tolist(),
        "max_relative_error": float(np.abs(relative).max()),
        "curve_strain": g.tolist(), "curve_stress_Pa": tau.tolist(),
    })
    if comm.rank == 0:
        out = scene.output_dir / f"{scene.name}_fit"
        # what produced it: the scene as resolved (the fitted value is the scene's start), the code
        write_json(out / "fit.json", {**result, "scene_fingerprint": scene.fingerprint,
                                      **run_record(scene.physics(), comm.size)})
        write_csv(out / "fit_curve.csv", [{"shear_strain": a, "shear_stress_Pa": b} for a, b in zip(g, tau)])
        if scene.outputs.pictures:
            fit_picture([result], out / "fit.png")
        print(format_table(["γ", "target Pa", "fitted Pa", "rel. error"],
                           [[a, b, c, d] for a, b, c, d in zip(gamma_t, tau_t, fitted, relative)]))
        print(f"{summary}; max relative error {np.abs(relative).max():.1%}")


def fit_picture(results: list[dict], path) -> None:
    """Paper Fig. 2 analogue: the fitted curves and the Yeoh continuum
    (Table 1) over the fibrin target."""
    from fenicsfiber.io.pictures import curve_picture
    from fenicsfiber.materials import Yeoh

    gamma_t, tau_t = np.array(SHEAR_TARGET).T
    gg = np.linspace(0, gamma_t.max(), 51)
    curves = {r["label"]: (r["curve_strain"], r["curve_stress_Pa"]) for r in results}
    curves["continuum (Yeoh, Table 1)"] = (gg, Yeoh().shear_stress(gg) * 1e3)
    curve_picture(curves, path, "shear strain γ", "shear stress τ (Pa)", "simple-shear fit (paper Fig. 2 analogue)",
                  {"fibrin target": (gamma_t, tau_t)})
