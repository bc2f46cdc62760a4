"""What a whole-cell run writes (rank 0; µm, Pa): ``metrics.json``, the radial profiles
as ``radial_profile*.csv`` (``r_um, u_um``), the vertical section as ``section.npz``
(``quads`` (n, 4, 2) of (x, z), ``s1_Pa``, and for fiber models ``delta_alpha``),
``status.json`` last, and the pictures: the decay plot and the section's maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fenicsfiber.io.tables import write_csv, write_json


def write_cell_results(out: Path, scene, lines, metrics: dict, record: dict, profiles: dict,
                       section: dict | None, reach: float) -> None:
    """Write a finished cell run into ``out``; ``lines`` are the model's node lines (x, y, z),
    and the pictures show ``reach`` µm around the centre."""
    write_json(out / "metrics.json", {**metrics, **record})
    for name, profile in profiles.items():
        suffix = "" if name == "surface" else f"_{name}"
        write_csv(out / f"radial_profile{suffix}.csv", [{"r_um": r, "u_um": v} for r, v in profile])
    if section is not None:
        np.savez(out / "section.npz", **section)
    if scene.outputs.pictures:
        _pictures(out, scene, lines, profiles["surface"], section, reach)
    write_json(out / "status.json", {"converged": True, "scene_fingerprint": scene.fingerprint, **record})


def _pictures(out: Path, scene, lines, surface: np.ndarray, section: dict | None, reach: float) -> None:
    from fenicsfiber.io.pictures import curve_picture, section_picture

    layout, h = scene.cell, scene.geometry.thickness
    r, v = surface.T
    keep = r > 0
    curve_picture({scene.model: (np.log10(r[keep]), np.log10(np.maximum(v[keep], 1e-30)))},
                  out / "decay.png", "log10 r (µm)", "log10 |u| (µm)",
                  f"{scene.name}: surface |u| along {layout.profile_angle:g}°")
    if section is None:
        return
    x, _, z = lines
    panels = {"σ1 (Pa)": (section["s1_Pa"], "magma", False)}
    if "delta_alpha" in section:
        panels["Δα (x–z plane)"] = (section["delta_alpha"], "coolwarm", True)
    section_picture(section["quads"], panels, out / "section.png",
                    f"{scene.name}: the vertical section y = 0 through the cell's centre, h = {h:g} µm",
                    (max(x[0], -reach), min(x[-1], reach), max(z[0], h - reach), h))
