"""Thickness sweeps of a traction scene: per-thickness runs, u_inf/h_crit fit, paper table.

The runs come from ``comparison.thickness_runs`` (a sweep is a comparison of one
scene): finished thicknesses whose provenance matches are reused, not run again.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from fenicsfiber.analysis import paper
from fenicsfiber.analysis.thickness import fit_saturation, normalised
from fenicsfiber.io.run_folder import RunFolder
from fenicsfiber.io.tables import format_table, write_csv, write_json
from fenicsfiber.scenes.comparison import thickness_runs, thicknesses_of

SUMMARY_KEYS = (
    "thickness_um", "fa_displacement_mean_um", "fa_displacement_sd_um",
    "fa_principal_stress_nodal_mean_Pa", "fa_principal_stress_nodal_sd_Pa",
    "fa_principal_stress_gauss_mean_Pa", "fa_principal_stress_gauss_sd_Pa",
    "top_displacement_max_um", "effective_stiffness_kPa", "depth_u_above_threshold_um",
    "newton_iterations", "cells", "wall_time_s",
)


def run_sweep(scene, thicknesses=None, comm=MPI.COMM_WORLD, progress: bool = True, reuse: bool = True,
              resume: bool = False) -> dict:
    """``scene`` at each thickness (default: its [sweep]); writes ``<name>_sweep/``."""
    runs = thickness_runs(scene, thicknesses_of(scene, thicknesses), comm, reuse, resume, progress)
    rows = [{k: run.get(k) for k in SUMMARY_KEYS} for run in runs]
    for row, k in zip(rows, normalised([r["effective_stiffness_kPa"] for r in rows])):
        row["effective_stiffness_normalised"] = float(k)
    summary = {"scene": scene.name, "model": scene.model, "runs": rows}
    if len(rows) >= 2:
        summary["saturation_fit"] = fit_saturation([r["thickness_um"] for r in rows],
                                                   [r["top_displacement_max_um"] for r in rows])
    with RunFolder(scene.output_dir / f"{scene.name}_sweep", comm) as out:
        if comm.rank == 0:
            write_json(out / "sweep.json", summary)
            write_csv(out / "sweep.csv", rows)
            if scene.outputs.pictures:
                from fenicsfiber.io.pictures import profile_picture

                profile_picture({f"h = {r['thickness_um']:g} µm": tuple(np.array(run["top_surface_profile"]).T)
                                 for r, run in zip(rows, runs)},
                                (scene.geometry.fa_start, scene.geometry.fa_end),
                                out / "top_surface_displacement.png", f"{scene.name}: top-surface |u|")
            print(sweep_table(summary))
    return summary


def sweep_table(summary: dict) -> str:
    model = summary["model"]
    rows = []
    for r in summary["runs"]:
        ref = paper.table2(model, r["thickness_um"]) or (None,) * 4
        rows.append([
            r["thickness_um"], r["fa_displacement_mean_um"], r["fa_displacement_sd_um"], ref[0], ref[1],
            r.get("fa_principal_stress_nodal_mean_Pa"), r.get("fa_principal_stress_nodal_sd_Pa"), ref[2], ref[3],
            r["effective_stiffness_kPa"], r["effective_stiffness_normalised"], r["depth_u_above_threshold_um"],
            r["wall_time_s"],
        ])
    text = format_table(
        ["h um", "u_FA", "sd", "paper", "sd", "s1_FA Pa", "sd", "paper", "sd", "K_eff kPa", "K/K10", "depth0.9", "time s"],
        rows,
    )
    if "saturation_fit" in summary:
        fit = summary["saturation_fit"]
        ref = paper.TABLE3.get(model)
        text += (f"\nu_inf = {fit['u_inf_um']:.3g} µm, h_crit = {fit['h_crit_um']:.3g} µm"
                 + (f"   (paper: {ref[0]} / {ref[1]} µm)" if ref else ""))
    return text
