import json
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from mpi4py import MPI

from conftest import REPO, clean_env
from fenicsfiber.errors import SceneError
from fenicsfiber.materials import Yeoh
from fenicsfiber.scenes import load_scene, parse_scene
from fenicsfiber.scenes.runner import run_scene, run_traction
from fenicsfiber.scenes.schema import PRESETS
from fenicsfiber.scenes.sweep import run_sweep

SWEEP = REPO / "demos" / "continuum_sweep.toml"
SHEAR = REPO / "demos" / "yeoh_shear.toml"
#: A coarse, few-step variant of the traction demo that runs in seconds.
FAST = {"geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "loading.steps": 3}


def raw(path=SWEEP):
    return tomllib.loads(path.read_text())


def test_demo_scenes_load():
    scene = load_scene(SWEEP)
    assert scene.geometry.thickness == 10.0 and scene.sweep_thickness == (10.0, 30.0, 50.0, 200.0)
    assert isinstance(scene.material, Yeoh) and scene.loading.steps == PRESETS["default"]["loading.steps"]["continuum"]
    assert load_scene(SHEAR).loading.max_shear_strain == 0.5


def test_saddle_check_is_on_unless_the_scene_turns_it_off():
    assert load_scene(SWEEP).solver["reject_saddles"] is True
    off = load_scene(SWEEP, {"solver.reject_saddles": False})
    assert off.solver["reject_saddles"] is False and off.fingerprint != load_scene(SWEEP).fingerprint


def test_preset_fills_in_only_what_the_scene_leaves_out(tmp_path):
    default, paper = load_scene(SWEEP), load_scene(SWEEP, {"preset": "paper"})
    assert (default.loading.steps, default.solver["petsc_options"]["snes_rtol"]) == (5, 1e-4)
    assert paper.loading.steps == 55 and "snes_rtol" not in paper.solver["petsc_options"]  # the problem's 1e-10
    # the mesh: the paper preset keeps the tensor layout of every earlier run
    assert (default.geometry.layout, paper.geometry.layout) == ("local", "tensor")
    assert load_scene(SWEEP, {"geometry.layout": "tensor"}).geometry.layout == "tensor"
    given = load_scene(SWEEP, {"preset": "paper", "loading.steps": 7, "solver.petsc_options.snes_rtol": 1e-6})
    assert (given.loading.steps, given.solver["petsc_options"]["snes_rtol"]) == (7, 1e-6)
    growth = load_scene(REPO / "demos" / "growth_traction.toml", {"preset": "paper"})
    assert growth.loading.steps == 55
    # growth's macro tolerance differs by preset: its stress noise is far above 1e-10
    assert growth.solver["petsc_options"]["snes_rtol"] == 1e-4
    growth_default = load_scene(REPO / "demos" / "growth_traction.toml")
    assert growth_default.solver["petsc_options"]["snes_rtol"] == 3e-3
    # the scene's own value wins over either preset
    given_in_file = tmp_path / "growth_given.toml"
    given_in_file.write_text((REPO / "demos" / "growth_traction.toml").read_text()
                             + "\n[solver.petsc_options]\nsnes_rtol = 2e-5\n")
    for preset in ("default", "paper"):
        assert load_scene(given_in_file, {"preset": preset}).solver["petsc_options"]["snes_rtol"] == 2e-5
    # growth's network stress tolerance: from the preset unless the scene gives one; not for
    # Delaunay (off) nor for a shear scene (its fit's own value)
    assert growth_default.network.solver["stress_rtol"] == PRESETS["default"]["network.solver.stress_rtol"]["growth"]
    assert growth.network.solver["stress_rtol"] == PRESETS["paper"]["network.solver.stress_rtol"]["growth"] == 1e-6
    assert load_scene(REPO / "demos" / "growth_traction.toml",
                      {"network.solver.stress_rtol": 1e-7}).network.solver["stress_rtol"] == 1e-7
    assert load_scene(REPO / "demos" / "delaunay_traction.toml").network.solver["stress_rtol"] == 0.0
    # where a step's network solves start: its second iterate's state by default, the committed
    # state (every earlier run's) under the paper preset
    for demo in ("growth_traction.toml", "delaunay_traction.toml"):
        assert load_scene(REPO / "demos" / demo).network.solver["start"] == "second_iterate"
        assert load_scene(REPO / "demos" / demo, {"preset": "paper"}).network.solver["start"] == "committed"
    # the boundary term of volume averaging: the paper's system under its preset; a scene's wins
    for demo in ("growth_traction.toml", "delaunay_traction.toml"):
        assert load_scene(REPO / "demos" / demo, {"preset": "paper"}).network.boundary_term is True
        assert (load_scene(REPO / "demos" / demo).network.boundary_term
                is PRESETS["default"]["network.boundary_term"][demo.split("_")[0]])
        assert load_scene(REPO / "demos" / demo, {"preset": "paper", "network.boundary_term": False}
                          ).network.boundary_term is False
    assert load_scene(REPO / "demos" / "plugin_traction.toml", {"preset": "paper"}).microscale.boundary_term is True
    with pytest.raises(SceneError, match="network.boundary_term must be true or false, got 1"):
        load_scene(REPO / "demos" / "delaunay_traction.toml", {"network.boundary_term": 1})
    with pytest.raises(SceneError, match="microscale.boundary_term must be true or false"):
        load_scene(REPO / "demos" / "plugin_traction.toml", {"microscale.boundary_term": "yes"})
    growth_shear = REPO / "demos" / "growth_shear.toml"
    assert load_scene(growth_shear).network.solver == load_scene(growth_shear, {"preset": "paper"}).network.solver
    # a shear scene's steps are its curve's points: no preset touches them
    assert load_scene(SHEAR, {"preset": "paper"}).loading == load_scene(SHEAR).loading
    assert "snes_rtol" not in load_scene(SHEAR).solver["petsc_options"]
    # the preset is resolved away: the same numbers under another preset are the same run
    spelled = load_scene(SWEEP, {"preset": "paper", "loading.steps": 5, "solver.petsc_options.snes_rtol": 1e-4,
                                 "geometry.layout": "local"})
    assert spelled.fingerprint == default.fingerprint != paper.fingerprint
    # a section that is not a table is reported as such, not filled in
    with pytest.raises(SceneError, match="solver must be a table"):
        load_scene(SWEEP, {"solver": 3})
    with pytest.raises(SceneError, match="petsc_options must be a table"):
        load_scene(SWEEP, {"solver.petsc_options": "lu"})
    with pytest.raises(SceneError, match="cannot set 'geometry.thickness.x': geometry.thickness is a value"):
        load_scene(SWEEP, {"geometry.thickness.x": 1.0})
    with pytest.raises(SceneError, match="preset must be one of \\['default', 'paper'\\]"):
        load_scene(SWEEP, {"preset": "fast"})


@pytest.mark.parametrize("key, value, field", [
    ("geometry.thickness", 0.0, "geometry.thickness"),
    ("geometry.thickness", -10.0, "geometry.thickness"),
    ("material.nu", 0.5, "material.nu"),
    ("material.nu", -1.0, "material.nu"),
    ("loading.total_force", -6.0, "loading.total_force"),
    ("loading.total_force", 0.0, "loading.total_force must be > 0"),  # K_eff would be 0/0: NaN in metrics.json
    ("geometry.fine_size", -0.6, "geometry.fine_size"),
    ("loading.steps", 5.5, "loading.steps"),
    ("loading.steps", 0, "loading.steps"),
    ("geometry.colour", "red", "geometry: unknown key"),
    ("model", "spaghetti", "model"),
    ("loading.type", "poke", "loading.type"),
    ("solver.volumetric_integration", "half", "solver.volumetric_integration"),
    ("sweep.thickness", [10.0, -1.0], "sweep.thickness"),
    ("output.pictures", "yes", "output.pictures"),
    ("solver.reject_saddles", "no", "solver.reject_saddles"),
])
def test_bad_scene_names_the_field(key, value, field):
    with pytest.raises(SceneError, match=field.replace(".", r"\.")):
        parse_scene(raw(), {key: value})


@pytest.mark.parametrize("section", ["material", "loading"])
def test_missing_section_rejected(section):
    data = raw()
    del data[section]
    with pytest.raises(SceneError, match=section):
        parse_scene(data)


def test_missing_material_type_rejected():
    data = raw()
    del data["material"]["type"]
    with pytest.raises(SceneError, match="material.type"):
        parse_scene(data)


def test_bad_scene_writes_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(SceneError):
        parse_scene(raw(), {"output.directory": str(out), "material.nu": 0.7})
    assert not out.exists()


def test_shear_demo_matches_analytic_yeoh(shared_tmp):
    scene = load_scene(SHEAR, {"output.directory": str(shared_tmp)})
    result = run_scene(scene, progress=False)
    gamma, tau = np.array(result["shear_strain"]), np.array(result["shear_stress_Pa"])
    assert len(gamma) == scene.loading.steps + 1 and gamma[-1] == pytest.approx(0.5)
    assert np.allclose(tau, scene.material.shear_stress(gamma) * 1e3, rtol=1e-9, atol=1e-9)
    if MPI.COMM_WORLD.rank == 0:
        assert (shared_tmp / "yeoh_shear" / "shear_curve.png").stat().st_size > 0
        assert len((shared_tmp / "yeoh_shear" / "shear_curve.csv").read_text().splitlines()) == 12


def test_traction_sweep_demo_small(shared_tmp):
    scene = load_scene(SWEEP, {**FAST, "output.directory": str(shared_tmp)})
    summary = run_sweep(scene, [10.0, 30.0], progress=False)
    rows = summary["runs"]
    assert [r["thickness_um"] for r in rows] == [10.0, 30.0]
    # a thicker gel is softer: larger FA displacement, smaller K_eff
    assert rows[1]["fa_displacement_mean_um"] > rows[0]["fa_displacement_mean_um"]
    assert rows[1]["effective_stiffness_normalised"] < 1.0
    for r in rows:  # K_eff = (F/A)/(ū/r̄) with F = 6 nN, A = 24 µm², r̄ = 12 µm
        assert r["effective_stiffness_kPa"] == pytest.approx(3.0 / r["fa_displacement_mean_um"])
        assert r["fa_principal_stress_nodal_mean_Pa"] > 0
    assert summary["saturation_fit"]["u_inf_um"] > rows[1]["top_displacement_max_um"]
    if MPI.COMM_WORLD.rank == 0:
        run_dir = shared_tmp / "continuum_h10"
        for name in ("fields.xdmf", "fields.h5", "metrics.json", "displacement.png", "top_surface_displacement.png"):
            assert (run_dir / name).stat().st_size > 0, name
        xdmf = (run_dir / "fields.xdmf").read_text()
        assert xdmf.count('Name="displacement"') == 2 * 3 + 1 and "max_principal_stress_kPa" in xdmf
        saved = json.loads((shared_tmp / "continuum_sweep" / "sweep.json").read_text())
        assert saved["runs"][0]["fa_displacement_mean_um"] == rows[0]["fa_displacement_mean_um"]


def test_partition_independent_fa_displacement(shared_tmp):
    """The traction scene on 1 and 2 ranks gives the same FA displacement (≤ 1e-8)."""
    overrides = {**FAST, "output.directory": str(shared_tmp), "output.xdmf": False, "output.pictures": False,
                 "output.stress": False}
    scene = load_scene(SWEEP, overrides)
    here = run_traction(scene, MPI.COMM_WORLD, progress=False)["fa_displacement_mean_um"]
    if MPI.COMM_WORLD.size > 1:
        # each rank alone, into a folder of its own (two runs into one folder would replace each other)
        alone = load_scene(SWEEP, {**overrides, "output.directory": f"{shared_tmp}/alone{MPI.COMM_WORLD.rank}"})
        other = run_traction(alone, MPI.COMM_SELF, progress=False)["fa_displacement_mean_um"]
    else:  # serial run: compare against the same scene on two ranks
        args = " ".join(f"--set {k}={str(v).lower() if isinstance(v, bool) else repr(v)}"
                        for k, v in overrides.items())
        cmd = (f"{REPO}/.venv/bin/mpirun -n 2 {sys.executable} -m fenicsfiber run {SWEEP} --quiet "
               f"{args} --set output.directory='{shared_tmp}/two'")
        done = subprocess.run(cmd, shell=True, capture_output=True, text=True, timeout=600, env=clean_env())
        assert done.returncode == 0, done.stderr
        other = json.loads((shared_tmp / "two" / "continuum_h10" / "metrics.json").read_text())
        assert other["ranks"] == 2
        other = other["fa_displacement_mean_um"]
    assert abs(here - other) <= 1e-8 * abs(other)


def test_continuum_scene_builds_nothing_else(tmp_path):
    """A continuum scene without pictures imports neither the fiber kernel nor pyvista."""
    code = f"""
import sys
from fenicsfiber.scenes import load_scene
from fenicsfiber.scenes.runner import run_scene
from mpi4py import MPI
scene = load_scene({str(SWEEP)!r}, {{**{FAST!r}, "output.directory": {str(tmp_path)!r}, "output.pictures": False,
                                     "output.xdmf": False, "output.stress": False}})
run_scene(scene, MPI.COMM_SELF, progress=False)
# (numba is not checked: FFCx itself imports it when installed)
print(sorted(m for m in ("pyvista", "vtk", "matplotlib", "fenicsfiber.networks") if m in sys.modules))
"""
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("one rank writes the file / starts the child process")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                          env=clean_env(), cwd=REPO)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"
    metrics = json.loads((tmp_path / "continuum_h10" / "metrics.json").read_text())
    assert "fa_principal_stress_nodal_mean_Pa" not in metrics and not (tmp_path / "continuum_h10" / "fields.xdmf").exists()


def test_fingerprint_normalises_numbers_and_includes_the_code_version(monkeypatch):
    from fenicsfiber import provenance

    assert load_scene(SWEEP, {"material.C20": 0}).fingerprint == load_scene(SWEEP, {"material.C20": 0.0}).fingerprint
    assert load_scene(SWEEP, {"loading.steps": 7}).fingerprint != load_scene(SWEEP).fingerprint
    before = load_scene(SWEEP).fingerprint
    monkeypatch.setattr(provenance, "code_version", lambda: {"package": "0.1.0", "sources": "edited"})
    assert load_scene(SWEEP).fingerprint != before  # an edit of the code makes saved runs stale


def test_the_fingerprint_follows_the_code_that_can_change_a_result(tmp_path):
    """Every package source was digested: an edit of the report or of a docstring made every
    saved run stale (the paper-preset growth runs take 45 min to 2.2 h each).  In fresh
    processes on a copy of the package: a comment in the report, a docstring and a
    comment in the kernel keep the fingerprint; one number of the kernel does not."""
    import shutil

    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("fresh processes from rank 0")
    package = tmp_path / "fenicsfiber"
    shutil.copytree(REPO / "fenicsfiber", package, ignore=shutil.ignore_patterns("__pycache__"))
    code = f"from fenicsfiber.scenes import load_scene; print(load_scene({str(SWEEP)!r}).fingerprint)"

    def fingerprint():
        env = {**clean_env(), "PYTHONPATH": str(tmp_path)}
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                              env=env, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        return done.stdout.split()[-1]

    def edit(name, old, new):
        path = package / name
        text = path.read_text()
        assert old in text
        path.write_text(text.replace(old, new, 1))

    before = fingerprint()
    edit("scenes/report.py", "\nimport ", "\n# a comment of the report's\nimport ")
    edit("scenes/report.py", '"""', '"""An edited docstring. ')
    edit("networks/kernel.py", '"""', '"""An edited docstring. ')
    edit("networks/kernel.py", "\nimport ", "\n# a comment in the kernel\nimport ")
    assert fingerprint() == before
    edit("networks/kernel.py", "\nimport ", "\nimport math as _unused\nimport ")  # code, however idle
    assert fingerprint() != before


def test_metrics_record_what_produced_them(shared_tmp):
    scene = load_scene(SWEEP, {**FAST, "output.directory": str(shared_tmp), "output.xdmf": False,
                               "output.pictures": False, "output.stress": False})
    run_traction(scene, MPI.COMM_WORLD, progress=False)
    if MPI.COMM_WORLD.rank == 0:
        for name in ("metrics.json", "status.json"):
            saved = json.loads((shared_tmp / "continuum_h10" / name).read_text())
            assert saved["scene_fingerprint"] == scene.fingerprint and saved["ranks"] == MPI.COMM_WORLD.size
            assert saved["scene_resolved"]["material"]["C10"] == 0.13 and saved["scene_resolved"]["loading"]["steps"] == 3
            assert len(saved["code_version"]["sources"]) == 16 and saved["command_line"]


@pytest.mark.parametrize("path, section, field", [
    (SWEEP, "material", "C10"), (SWEEP, "material", "nu"), (SWEEP, "loading", "total_force"),
    (SWEEP, "geometry", "thickness"), (SHEAR, "loading", "max_shear_strain"),
])
def test_physics_fields_have_no_silent_default(path, section, field):
    """A scene without C10, the FA force or the thickness was run with the paper's values."""
    data = raw(path)
    del data[section][field]
    with pytest.raises(SceneError, match=rf"missing field\(s\) .*{section}\.{field}"):
        parse_scene(data)


@pytest.mark.parametrize("name", ["../escaped", "a/b", "/abs", ".hidden", "", "-x", "a b"])
def test_scene_name_must_be_a_folder_name(name):
    """A scene named ../escaped wrote outside the output directory."""
    with pytest.raises(SceneError, match="name must be a folder name"):
        parse_scene(raw(), {"name": name})


def test_set_into_a_value_is_an_error_not_a_traceback():
    with pytest.raises(SceneError, match="geometry.thickness is a value"):
        parse_scene(raw(), {"geometry.thickness.x": 1})


def test_sweep_checks_every_thickness_before_the_first_run(shared_tmp):
    """`sweep --thickness 10 -5` ran (and replaced) h = 10 before rejecting -5; 10 and
    10.0000001 wrote into one folder; a shear scene or output.metrics = false gave
    tracebacks."""
    from fenicsfiber.scenes.sweep import run_sweep

    scene = load_scene(SWEEP, {**FAST, "output.directory": str(shared_tmp)})
    with pytest.raises(SceneError, match="thickness must be > 0"):
        run_sweep(scene, [10.0, -5.0], progress=False)
    with pytest.raises(SceneError, match="map to one result folder 'continuum_h10'"):
        run_sweep(scene, [10.0, 10.0000001], progress=False)
    with pytest.raises(SceneError, match="output.metrics = true"):
        run_sweep(load_scene(SWEEP, {**FAST, "output.directory": str(shared_tmp), "output.metrics": False}),
                  [10.0], progress=False)
    with pytest.raises(SceneError, match="focal_adhesion"):
        run_sweep(load_scene(SHEAR, {"output.directory": str(shared_tmp)}), [10.0], progress=False)
    assert not any(shared_tmp.iterdir())  # nothing was run or written


@pytest.mark.parametrize("scene_file, extra", [
    (SWEEP, {}),
    (REPO / "demos" / "delaunay_traction.toml", {"network.count": 4, "geometry.thickness": 5.0}),
])
def test_iterative_solver_with_multigrid_gives_the_direct_answer(shared_tmp, scene_file, extra):
    """GMRES + GAMG (rigid-body near-null space) through [solver.petsc_options] against MUMPS LU."""
    common = {**FAST, **extra, "output.directory": str(shared_tmp), "output.xdmf": False, "output.pictures": False}
    direct = run_traction(load_scene(scene_file, {**common, "name": "direct"}), progress=False)
    krylov = run_traction(load_scene(scene_file, {
        **common, "name": "krylov", "solver.petsc_options.ksp_type": "gmres", "solver.petsc_options.pc_type": "gamg",
        "solver.petsc_options.ksp_rtol": 1e-12, "solver.petsc_options.ksp_max_it": 500}), progress=False)
    for key in ("fa_displacement_mean_um", "fa_principal_stress_gauss_mean_Pa", "top_displacement_max_um"):
        assert abs(krylov[key] - direct[key]) <= 1e-8 * abs(direct[key]), key
