"""`fenicsfiber report`: the page from saved runs only, every figure loaded in a real browser,
and the saved maps and networks checked against independent computations."""

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from conftest import REPO
from fenicsfiber.errors import SceneError
from network_oracles import boundary_forces
from fenicsfiber.scenes import load_scene
from fenicsfiber.scenes.comparison import run_comparison
from fenicsfiber.scenes.report import write_report
from fenicsfiber.scenes.runner import run_scene

GEL = {"output.xdmf": False, "geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "loading.steps": 3}
THICKNESSES = [10.0, 30.0]
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def scenes(folder, **delaunay):
    out = {"output.directory": str(folder)}
    return [load_scene(REPO / "demos" / "continuum_sweep.toml", {**GEL, **out}),
            load_scene(REPO / "demos" / "delaunay_traction.toml", {**GEL, **out, "network.count": 6, **delaunay}),
            load_scene(REPO / "demos" / "yeoh_shear.toml", out)]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    folder = MPI.COMM_WORLD.bcast(str(tmp_path_factory.mktemp("report")) if MPI.COMM_WORLD.rank == 0 else None)
    traction, delaunay, shear = scenes(folder)
    summary = run_comparison([traction, delaunay], THICKNESSES, progress=False)
    run_scene(shear, progress=False)
    page = write_report([traction, delaunay, shear], THICKNESSES, movies=True)
    return folder, page, summary


def test_a_missing_or_stale_run_is_refused_before_anything_is_written(report, shared_tmp):
    with pytest.raises(SceneError, match=r"scene 'continuum': no finished run .* at h = 10, 30 µm"):
        write_report(scenes(shared_tmp)[:1], THICKNESSES)
    assert not (shared_tmp / "report").exists()
    folder, page, _ = report
    before = page.read_bytes()
    with pytest.raises(SceneError, match=r"scene 'delaunay': no finished run"):  # other physics: stale
        write_report(scenes(folder, **{"fibers.EfAf": 7.0}), THICKNESSES)
    assert page.read_bytes() == before


def test_every_figure_loads_in_a_browser_and_the_page_holds_the_numbers(report):
    folder, page, summary = report
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("rank 0 wrote the page; the other ranks took part in the runs")
    text = page.read_text()
    images = re.findall(r'<img src="([^"]+)"', text)
    # Figs 2, 3, 4, 5, 6, 7 (α, Δα), 8–9 and the two movies of the Delaunay networks
    assert len(images) == 10 and all((page.parent / name).stat().st_size > 1000 for name in images)
    delaunay = summary["models"]["delaunay"]["runs"][0]
    assert f"{delaunay['fa_displacement_mean_um']:.3g}" in text
    assert "<td>368</td>" in text  # the paper's Delaunay σ1 at h = 10 µm (Table 2)
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        if os.environ.get("FENICSFIBER_REQUIRE_BROWSER"):
            pytest.fail("chromium is not installed (.ci/run installs Debian's chromium)")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    dom = subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={page.parent.parent / 'chromium'}",
                          "--virtual-time-budget=10000", "--dump-dom", page.as_uri()],
                         capture_output=True, text=True, timeout=120).stdout
    assert f'data-figures-loaded="{len(images)}/{len(images)}"' in dom


def test_saved_maps_give_the_fa_displacement_of_the_metrics(report):
    folder, _, summary = report
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("rank 0 reads what it wrote")
    for name, entry in summary["models"].items():
        for run in entry["runs"]:
            h = run["thickness_um"]
            maps = np.load(f"{folder}/{name}_h{h:g}/maps.npz")
            corners = maps["corners"].reshape(-1, 3)
            u = maps["corner_u"].reshape(-1, 3)
            # unique nodes on the top surface inside the FA band (x in [9, 15])
            keys, first = np.unique(np.round(corners, 9), axis=0, return_index=True)
            on_fa = (np.abs(keys[:, 1] - h) < 1e-9) & (keys[:, 0] >= 9 - 1e-9) & (keys[:, 0] <= 15 + 1e-9)
            assert on_fa.sum() >= 4
            mean = np.linalg.norm(u[first[on_fa]], axis=1).mean()
            assert mean == pytest.approx(run["fa_displacement_mean_um"], rel=1e-12)
            cells = json.loads(Path(f"{folder}/{name}_h{h:g}/metrics.json").read_text())["cells"]
            assert len(maps["s1_Pa"]) == len(maps["corners"]) == cells


def test_tracked_networks_are_in_equilibrium_at_every_step(report):
    folder, _, _ = report
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("rank 0 reads what it wrote")
    saved = np.load(f"{folder}/delaunay_h10/networks.npz")
    for name, (x, depth) in {"A": (6.0, 1.0), "B": (9.3, 0.3)}.items():
        point = saved[f"{name}_point"]
        assert np.hypot(point[0] - x, point[1] - (10 - depth)) < 1.5  # within one coarse FA element
        frames, loads = saved[f"{name}_frames"], saved[f"{name}_loads"]
        assert len(frames) == GEL["loading.steps"] and loads[-1] == pytest.approx(1.0)
        for frame in frames:
            force = boundary_forces(saved[f"{name}_reference"], frame, saved[f"{name}_fibers"],
                                    float(saved["EfAf"]), float(saved["B"]))
            interior = ~saved[f"{name}_boundary"]
            assert np.abs(force[interior]).max() <= 1e-6 * np.abs(force).max()


def test_the_boundary_term_study_joins_the_comparison_section(report, shared_tmp):
    """report --boundary-term: the study's rows with and without the term (here the small
    Delaunay run of the comparison and the same scene with the term) beside the paper."""
    from fenicsfiber.analysis.boundary_term import study_row

    folder, page, summary = report
    traction, delaunay, shear = scenes(folder)
    with_term = load_scene(REPO / "demos" / "delaunay_traction.toml",
                           {**GEL, "output.directory": str(folder), "network.count": 6, "name": "delaunay_term",
                            "network.boundary_term": True, "geometry.thickness": 10.0})
    on = run_scene(with_term, progress=False)
    off = summary["models"]["delaunay"]["runs"][0]
    thick = summary["models"]["delaunay"]["runs"][1]  # h = 30 µm: Table 3's fit of the "off" rows
    rows = [study_row("delaunay", 10.0, False, off), study_row("delaunay", 10.0, True, on),
            study_row("delaunay", 30.0, False, thick)]
    study = Path(MPI.COMM_WORLD.bcast(str(shared_tmp / "boundary_term.json")))
    if MPI.COMM_WORLD.rank == 0:
        study.write_text(json.dumps({"comparison": rows}))
    MPI.COMM_WORLD.barrier()
    page = write_report([traction, delaunay, shear], THICKNESSES, boundary_term=study)
    if MPI.COMM_WORLD.rank == 0:
        text = page.read_text()
        assert "With and without the boundary term of equation (5)" in text
        assert f"<td>{on['fa_displacement_mean_um']:.3g}</td>" in text and on["boundary_term_ratio_fa_mean"] > 0
        assert f"<td>{on['wall_time_s'] / off['wall_time_s']:.3g}</td>" in text
        # u_inf of the two thicknesses without the term: the comparison's own fit of them
        assert f"<td>{summary['models']['delaunay']['saturation_fit']['u_inf_um']:.3g}</td>" in text
    broken = Path(MPI.COMM_WORLD.bcast(str(shared_tmp / "broken.json")))
    if MPI.COMM_WORLD.rank == 0:
        broken.write_text(json.dumps({"rows": []}))
    MPI.COMM_WORLD.barrier()
    with pytest.raises(SceneError, match="--boundary-term .*broken.json: not a boundary_term.py result"):
        write_report([traction, delaunay, shear], THICKNESSES, boundary_term=broken)
