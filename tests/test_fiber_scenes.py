"""Fiber-model scenes: validation, library cache, shear fit, a small traction run."""

import json
import tomllib

import pytest
from mpi4py import MPI

from conftest import REPO
from fenicsfiber.errors import SceneError
from fenicsfiber.scenes import load_scene, parse_scene
from fenicsfiber.scenes.fit import fit_fiber_stiffness
from fenicsfiber.scenes.runner import run_traction

SHEAR = REPO / "demos" / "delaunay_shear.toml"
TRACTION = REPO / "demos" / "continuum_sweep.toml"
DELAUNAY_DEMO = REPO / "demos" / "delaunay_traction.toml"
GROWTH_SHEAR = REPO / "demos" / "growth_shear.toml"
GROWTH_DEMO = REPO / "demos" / "growth_traction.toml"
#: A coarse, few-step variant of the Delaunay traction demo.
DELAUNAY_FAST = {"name": "delaunay_small", "network.count": 6, "geometry.fine_size": 1.5,
                 "geometry.coarse_size": 8.0, "geometry.thickness": 5.0, "loading.steps": 3}


def test_shear_demo_loads():
    scene = load_scene(SHEAR)
    assert scene.model == "delaunay" and scene.fibers.B == 3.0 and scene.network.count == 24


@pytest.mark.parametrize("key, value, field", [
    ("fibers.B", 0.0, "fibers.B"),
    ("fibers.EfAf", -1.0, "fibers.EfAf"),
    ("fibers.volume_fraction", 1.5, "fibers.volume_fraction"),
    ("network.count", 0, "network.count"),
    ("network.colour", 1, "network: unknown"),
    ("network.generator", {"spacing": 0.1, "holes": 2}, "network.generator"),
    ("network.generator", {"boundary": "cut"}, "network.generator: Delaunay generator: boundary"),
    ("network.generator", {"margin": 5.0}, r"network.generator: Delaunay generator: margin must be a number in \[0.0, 2.0\]"),
    ("network.solver", {"predictor": "no"}, "network solver predictor must be true or false"),
    ("material.type", "yeoh", "material.type"),
])
def test_bad_fiber_scene_names_the_field(key, value, field):
    raw = tomllib.loads(SHEAR.read_text())
    if key == "material.type":
        raw["material"] = {"type": "yeoh"}
        with pytest.raises(SceneError, match=field.replace(".", r"\.")):
            parse_scene(raw)
        return
    with pytest.raises(SceneError, match=field.replace(".", r"\.")):
        parse_scene(raw, {key: value})


def test_fiber_sections_need_a_fiber_model():
    raw = tomllib.loads(TRACTION.read_text())
    raw["fibers"] = {"EfAf": 1.0, "B": 3.0, "volume_fraction": 0.01, "fiber_radius": 0.05}
    with pytest.raises(SceneError, match=r"\[fibers\] is only for"):
        parse_scene(raw)
    raw = tomllib.loads(SHEAR.read_text())
    del raw["fibers"]
    with pytest.raises(SceneError, match=r"missing section \[fibers\]"):
        parse_scene(raw)


def test_delaunay_shear_fit_within_ten_percent(shared_tmp, network_cache):
    """docs/model.md §5 target from γ = 0.1 to 0.5 (2 network draws for speed; the CLI default is 3)."""
    scene = load_scene(SHEAR, {"output.directory": str(shared_tmp), "output.pictures": False})
    result = fit_fiber_stiffness(scene, draws=2)
    assert result["max_relative_error"] <= 0.10
    # the scene's documented Ef·Af is what the (3-draw) fit gives
    assert abs(result["EfAf_nN"] - scene.fibers.EfAf) <= 0.2 * scene.fibers.EfAf
    assert result["EfAf_sd_nN"] < 0.2 * result["EfAf_nN"]
    assert len(list((network_cache / "networks").glob("delaunay-*.npz"))) >= 2  # one cached library per draw
    if MPI.COMM_WORLD.rank == 0:
        saved = json.loads((shared_tmp / "delaunay_shear_fit" / "fit.json").read_text())
        assert saved["EfAf_nN"] == result["EfAf_nN"]


def test_fit_weighting_and_strain_range(shared_tmp):
    """Fitted to γ = 0.1 alone the curve passes through that target point (τ is nearly
    linear in Ef·Af: the sheared block's F is nearly homogeneous); the absolute misfit
    weights the large stresses, so it fits γ = 0.5 better than the relative one does."""
    scene = load_scene(SHEAR, {"output.directory": str(shared_tmp), "output.pictures": False})
    fits = {(w, g): fit_fiber_stiffness(scene, draws=1, weighting=w, max_strain=g)
            for w, g in (("relative", 0.1), ("relative", None), ("absolute", None))}
    first = fits["relative", 0.1]
    assert first["fitted_up_to_strain"] == 0.1 and abs(first["relative_error"][0]) <= 2e-3
    assert abs(first["relative_error"][0]) < abs(fits["relative", None]["relative_error"][0]) / 5
    assert abs(fits["absolute", None]["relative_error"][-1]) < abs(fits["relative", None]["relative_error"][-1])
    with pytest.raises(SceneError, match="weighting must be one of"):
        fit_fiber_stiffness(scene, draws=1, weighting="squared")
    with pytest.raises(SceneError, match=r"max_strain must be >= 0.1"):
        fit_fiber_stiffness(scene, draws=1, max_strain=0.05)
    with pytest.raises(SceneError, match=r"min_strain must be <= 0.5"):
        fit_fiber_stiffness(scene, draws=1, min_strain=0.6)
    with pytest.raises(SceneError, match=r"min_strain \(0.4\) must be <= max_strain \(0.3\)"):
        fit_fiber_stiffness(scene, draws=1, min_strain=0.4, max_strain=0.3)


def test_fit_rejects_a_continuum_scene():
    with pytest.raises(SceneError, match="fiber model"):
        fit_fiber_stiffness(load_scene(REPO / "demos" / "yeoh_shear.toml"))


def test_delaunay_traction_demo_small(shared_tmp):
    scene = load_scene(DELAUNAY_DEMO, {**DELAUNAY_FAST, "output.directory": str(shared_tmp)})
    assert scene.loading.total_force == 6.0 and scene.fibers.EfAf == load_scene(SHEAR).fibers.EfAf
    metrics = run_traction(scene, MPI.COMM_WORLD, progress=False)
    assert metrics["converged"] and metrics["fa_displacement_mean_um"] > 0
    assert metrics["fa_principal_stress_nodal_mean_Pa"] > 0
    # microstructure: fibers align under the FA; forces split into tension and compression
    assert metrics["delta_alpha_top_elements_to_fa_end"] > 0
    assert 0 < metrics["fa_fiber_tension_fraction"] < 1 and metrics["fa_networks"] > 0
    assert metrics["fa_fiber_force_max"] > 0 > metrics["fa_fiber_force_min"]
    assert 0 <= metrics["depth_delta_alpha_above_threshold_um"] <= 5.0
    if MPI.COMM_WORLD.rank == 0:
        run_dir = shared_tmp / "delaunay_small_h5"
        assert (run_dir / "displacement.png").exists()
        xdmf = (run_dir / "fields.xdmf").read_text()
        assert all(f'Name="{n}"' in xdmf for n in ("alpha", "delta_alpha", "alignment_direction"))


def test_skipped_network_solves_leave_the_answer_exact(shared_tmp):
    """network.solver.skip_tol linearises barely moved networks during Newton, and the
    problem re-checks every converged state with all of them solved: ū_FA and σ1 equal the
    run without the shortcut to the Newton tolerance, while a share of the solves was skipped."""
    runs = {}
    for tol in (0.0, 0.02):
        # the paper preset's macro tolerance (1e-10): "equal" means to the Newton tolerance
        scene = load_scene(DELAUNAY_DEMO, {**DELAUNAY_FAST, "preset": "paper", "name": f"skip{tol:g}",
                                           "output.directory": str(shared_tmp),
                                           "output.xdmf": False, "output.pictures": False,
                                           "network.solver.skip_tol": tol})
        runs[tol] = run_traction(scene, MPI.COMM_WORLD, progress=False)
    exact, skipping = runs[0.0], runs[0.02]
    assert exact["network_solves_skipped_fraction"] == 0.0
    assert skipping["network_solves_skipped_fraction"] > 0.1
    for key in ("fa_displacement_mean_um", "fa_principal_stress_nodal_mean_Pa", "delta_alpha_top_elements_to_fa_end"):
        assert skipping[key] == pytest.approx(exact[key], rel=1e-6)


def test_growth_shear_fit(shared_tmp):
    """Growth networks (B = 0.2) fitted by Ef·Af alone: within 12 % of the fibrin target
    from γ = 0.2 to 0.5 and softer than it at γ = 0.1 (floppy at small strain; the
    curve's shape is the networks', Ef·Af only scales it)."""
    scene = load_scene(GROWTH_SHEAR, {"output.directory": str(shared_tmp), "output.pictures": False})
    result = fit_fiber_stiffness(scene, draws=1)
    errors = dict(zip(result["target_strain"], result["relative_error"]))
    assert all(abs(errors[g]) <= 0.12 for g in (0.2, 0.3, 0.4, 0.5))
    assert -0.35 < errors[0.1] < 0
    assert 10.0 < result["EfAf_nN"] < 40.0


def test_growth_traction_demo_small(shared_tmp):
    scene = load_scene(GROWTH_DEMO, {**DELAUNAY_FAST, "name": "growth_small", "output.directory": str(shared_tmp),
                                     "output.pictures": False})
    assert scene.fibers.EfAf == load_scene(GROWTH_SHEAR).fibers.EfAf and scene.fibers.B == 0.2
    metrics = run_traction(scene, MPI.COMM_WORLD, progress=False)
    assert metrics["converged"] and metrics["fa_displacement_mean_um"] > 0
    assert 0 <= metrics["networks_regularised_last_fraction"] <= metrics["networks_regularised_max_fraction"] < 0.2
    assert metrics["delta_alpha_top_elements_to_fa_end"] > 0
    # one network evaluation per residual: each solve's first one plus one per Newton iteration
    assert metrics["network_evaluations"] >= metrics["newton_iterations"] + metrics["load_steps"]
    # a step retried with the stress tolerance tightened says why its first try failed
    assert (metrics["load_steps_tightened"] == 0) == (metrics["load_steps_tightened_because"] == "")
    assert metrics["load_steps_tightened_because"].count("load factor") == metrics["load_steps_tightened"]
    assert (0 < metrics["time_network_kernel_s"] < metrics["time_stress_update_s"] < metrics["wall_time_s"])
    # round robin: Gauss point p on rank p mod size, the largest share ceil(N / size) of N points
    size, points = MPI.COMM_WORLD.size, 8 * metrics["cells"]
    assert metrics["network_points_imbalance"] == -(-points // size) / (points / size)


def test_generator_and_solver_defaults_are_part_of_the_fingerprint(monkeypatch):
    """A changed default must not let a cached library or a saved run of the old
    defaults be reused: the scene spells the defaults out."""
    from fenicsfiber.networks.library import GENERATORS

    scene = load_scene(DELAUNAY_DEMO)
    defaults = GENERATORS["delaunay"][1]
    assert scene.network.generator == defaults and scene.network.solver["max_iterations"] > 0
    monkeypatch.setitem(defaults, "margin", defaults["margin"] + 0.05)
    changed = load_scene(DELAUNAY_DEMO)
    assert changed.network.generator["margin"] == defaults["margin"]
    assert changed.fingerprint != scene.fingerprint


def test_volumetric_rule_defaults_per_model_and_locking_is_refused():
    """Fiber models integrate their matrix at the networks' 8 Gauss points unless the scene
    says otherwise (then honoured: tests/test_coupling.py); the continuum is reduced;
    full integration of a nearly incompressible matrix is refused at parse time."""
    assert load_scene(GROWTH_DEMO).solver["volumetric_integration"] == "full"
    assert load_scene(GROWTH_DEMO, {"solver.volumetric_integration": "reduced"}).solver[
        "volumetric_integration"] == "reduced"
    with pytest.raises(SceneError, match="material.nu = 0.4999 >= 0.499"):
        load_scene(GROWTH_DEMO, {"material.nu": 0.4999})
    assert load_scene(GROWTH_DEMO, {"material.nu": 0.4999, "solver.volumetric_integration": "reduced"})


def test_library_cache_key_includes_the_generator_code(monkeypatch, network_cache):
    """The library cache key had no code version: an edited generator reused old networks."""
    from fenicsfiber.scenes import fiber_model

    spec = load_scene(DELAUNAY_DEMO, {"network.count": 2, "network.seed": 77}).network
    pattern = "delaunay-*.npz"
    before = set(MPI.COMM_WORLD.bcast(sorted(p.name for p in (network_cache / "networks").glob(pattern))
                                      if (network_cache / "networks").exists() else []))
    fiber_model.cached_library("delaunay", spec, MPI.COMM_WORLD)
    fiber_model.cached_library("delaunay", spec, MPI.COMM_WORLD)  # cached: no new file
    monkeypatch.setattr(fiber_model, "code_digest", lambda files: "edited generator")
    fiber_model.cached_library("delaunay", spec, MPI.COMM_WORLD)
    MPI.COMM_WORLD.barrier()
    after = set(p.name for p in (network_cache / "networks").glob(pattern))
    assert len(after - before) == 2
