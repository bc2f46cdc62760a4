"""The continuum/growth/Delaunay comparison: table beside the paper's, K_eff ratios, reuse of saved runs."""

import json

import pytest
from mpi4py import MPI

from conftest import REPO
from fenicsfiber.analysis import paper
from fenicsfiber.errors import SceneError
from fenicsfiber.scenes import comparison, load_scene, runner
from fenicsfiber.scenes.comparison import run_comparison

COARSE = {"geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "loading.steps": 3}


def scenes(directory):
    common = {**COARSE, "output.directory": str(directory)}
    continuum = load_scene(REPO / "demos" / "continuum_sweep.toml", {**common, "name": "continuum_small"})
    delaunay = load_scene(REPO / "demos" / "delaunay_traction.toml", {**common, "name": "delaunay_small", "network.count": 6})
    return [continuum, delaunay]


def test_comparison_table_ratios_and_reuse(shared_tmp, monkeypatch):
    monkeypatch.setattr(comparison, "RISE_SPAN", (10.0, 5.0))  # the paper's is 50 → 200 µm
    summary = run_comparison(scenes(shared_tmp), [10.0, 5.0], progress=False)
    for name, model in (("continuum_small", "continuum"), ("delaunay_small", "delaunay")):
        entry = summary["models"][name]
        assert entry["model"] == model
        u = [r["fa_displacement_mean_um"] for r in entry["runs"]]
        K = [r["effective_stiffness_kPa"] for r in entry["runs"]]
        assert u[1] < u[0] and K[1] > K[0]  # a thinner gel on a rigid base is stiffer
        assert entry["fa_displacement_rise"] == pytest.approx(u[1] / u[0] - 1, rel=1e-12)
    # the fiber model reports its microstructure columns, the continuum leaves them empty
    assert summary["models"]["delaunay_small"]["runs"][0]["delta_alpha_top_elements_to_fa_end"] > 0
    assert summary["models"]["continuum_small"]["runs"][0]["delta_alpha_top_elements_to_fa_end"] is None
    # and the time of its networks per rank, slowest / mean (no microscale model: none)
    fiber_run = runner.saved_metrics(scenes(shared_tmp)[1].with_thickness(10.0))
    assert summary["models"]["delaunay_small"]["runs"][0]["kernel_imbalance"] == fiber_run["network_kernel_imbalance"]
    assert summary["models"]["continuum_small"]["runs"][0]["kernel_imbalance"] is None
    if MPI.COMM_WORLD.rank == 0:
        out = shared_tmp / "comparison"
        assert (out / "effective_stiffness.png").stat().st_size > 0
        table = (out / "comparison.md").read_text()
        assert f"{paper.table2('delaunay', 10)[0]:.4g}" in table and "u_inf" in table
        assert "u_FA rise 10-5 %" in table
        assert json.loads((out / "comparison.json").read_text()) == json.loads(json.dumps(summary))

    # saved runs with the same physics are reused, not run again
    def no_run(*args, **kwargs):
        raise AssertionError("a matching saved run was run again")

    monkeypatch.setattr(runner, "run_traction", no_run)
    again = run_comparison(scenes(shared_tmp), [10.0, 5.0], progress=False)
    assert again == json.loads(json.dumps(summary))
    # a changed physics field (the FA force) changes the fingerprint: that run is redone
    calls = []
    monkeypatch.setattr(runner, "run_traction", lambda scene, comm, progress, resume: calls.append(scene) or {})
    changed = scenes(shared_tmp)[0]
    with pytest.raises(KeyError):  # the stub returns no metrics; what matters is that it was called
        run_comparison([load_scene(REPO / "demos" / "continuum_sweep.toml",
                                   {**COARSE, "output.directory": str(shared_tmp), "name": changed.name,
                                    "loading.total_force": 5.0})], [10.0], progress=False)
    assert len(calls) == 1 and calls[0].loading.total_force == 5.0


def test_comparison_rejects_bad_input(shared_tmp):
    continuum, _ = scenes(shared_tmp)
    with pytest.raises(SceneError, match="names must differ"):
        run_comparison([continuum, continuum], [10.0])
    with pytest.raises(SceneError, match="focal_adhesion"):
        run_comparison([load_scene(REPO / "demos" / "yeoh_shear.toml")], [10.0])
    with pytest.raises(SceneError, match="at least one"):
        run_comparison([], [10.0])


def test_paper_stiffness_ratio_is_the_displacement_ratio():
    # growth −26 %, −7 %, −7 % between successive thicknesses (docs/model.md §4)
    ratios = [paper.stiffness_ratio("growth", h) for h in (10, 30, 50, 200)]
    assert ratios[0] == 1.0
    assert [round(1 - b / a, 2) for a, b in zip(ratios, ratios[1:])] == [0.26, 0.07, 0.07]
    assert paper.stiffness_ratio("growth", 12.5) is None
