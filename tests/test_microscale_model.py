"""Scenes with a plug-in microscale model (``model = "microscale"``,
fenicsfiber.scenes.microscale_model).

The plug-in is the demo's numpy neo-Hookean law (demos/plugin_microscale_model.py), as
demos/plugin_traction.toml names it.  Its twins are the continuum scene with the UFL
``NeoHookean`` at the same full 2×2×2 rule (the same law: the same Newton path, the same
answer) and the analytic simple-shear stress G γ.  tests/microscale_plugins.py holds the
plug-ins behind other contracts: no restart, a state that changes the stress, no model."""

import datetime
import hashlib
import json
import subprocess
import sys
import tomllib
import uuid

import numpy as np
import pytest
from conftest import REPO, clean_env, stop_after
from mpi4py import MPI

from fenicsfiber.analysis.paper import SHEAR_TARGET
from fenicsfiber.errors import SceneError
from fenicsfiber.scenes import load_scene, parse_scene
from fenicsfiber.scenes.fit import fit_plugin_parameter
from fenicsfiber.scenes.runner import run_scene, run_traction

PLUGIN = REPO / "demos" / "plugin_traction.toml"
SHEAR = REPO / "demos" / "plugin_shear.toml"
DEMOS = REPO / "demos"
#: the coarse gel, few steps, no files but the metrics
FAST = {"geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "loading.steps": 3, "output.xdmf": False,
        "output.pictures": False}
COMPARED = ("fa_displacement_mean_um", "fa_principal_stress_gauss_mean_Pa", "top_displacement_max_um",
            "depth_u_above_threshold_um")
#: the tests' plug-ins (Forgetful, Softening, and some that build no model)
PLUGINS = REPO / "tests"


def raw(path=PLUGIN):
    return tomllib.loads(path.read_text())


#: the demo scene's plug-in parameters
G, NU = (raw()["microscale"]["parameters"][k] for k in ("G", "nu"))


def twin():
    """The continuum scene with the UFL neo-Hookean law the plug-in computes in numpy."""
    scene = raw()
    del scene["microscale"], scene["sweep"]
    scene.update(name="twin", model="continuum", material={"type": "neo_hookean", "G": G, "nu": NU},
                 solver={"volumetric_integration": "full"})
    return scene


@pytest.mark.parametrize("matrix_G", [None, 0.06])
def test_plugin_scene_is_its_continuum_twin(shared_tmp, matrix_G):
    """The plug-in alone, and the plug-in (G − 0.06) plus a neo-Hookean [material] matrix
    (G 0.06 kPa, the same ν: the laws add), against the UFL law of G at the same rule."""
    overrides = {**FAST, "output.directory": str(shared_tmp)}
    plugin = raw()
    if matrix_G is not None:
        plugin["microscale"]["parameters"]["G"] = G - matrix_G
        plugin["material"] = {"type": "neo_hookean", "G": matrix_G, "nu": NU}
    scene = parse_scene(plugin, overrides, base=DEMOS)
    assert (scene.solver["volumetric_integration"], scene.loading.steps) == ("full", 3)
    ours = run_traction(scene, progress=False)
    theirs = run_traction(parse_scene(twin(), overrides), progress=False)
    assert ours["newton_iterations"] == theirs["newton_iterations"]
    for key in COMPARED:
        assert abs(ours[key] - theirs[key]) <= 1e-10 * abs(theirs[key]), key
    # the plug-in's own accounting: one evaluation per Newton residual at least, and the
    # model's reported work (1 per point whose F moved) at most every point of each
    assert ours["microscale_evaluations"] >= ours["newton_iterations"]
    assert 0 < ours["microscale_iterations"] <= ours["microscale_evaluations"] * ours["cells"] * 8


def test_plugin_shear_is_the_analytic_neo_hookean(shared_tmp):
    scene = raw()
    scene.pop("sweep"), scene.pop("geometry")
    scene.update(name="plugin_shear", geometry={"size": 1.0, "cells": 2},
                 loading={"type": "simple_shear", "max_shear_strain": 0.5, "steps": 5},
                 output={"directory": str(shared_tmp), "pictures": False})
    result = run_scene(parse_scene(scene, base=DEMOS), progress=False)
    gamma, tau = np.array(result["shear_strain"]), np.array(result["shear_stress_Pa"])
    # homogeneous simple shear of a neo-Hookean solid: J = 1, τ = G γ
    assert np.allclose(tau, G * gamma * 1e3, rtol=1e-9, atol=1e-9)
    if MPI.COMM_WORLD.rank == 0:
        assert (shared_tmp / "plugin_shear" / "shear_curve.csv").exists()


def test_the_plugin_source_and_parameters_are_in_the_fingerprint(tmp_path):
    plugin = tmp_path / "plugin_microscale_model.py"
    plugin.write_bytes((DEMOS / "plugin_microscale_model.py").read_bytes())
    first = parse_scene(raw(), base=tmp_path)
    assert first.microscale.path == str(plugin) and first.fingerprint == parse_scene(raw(), base=tmp_path).fingerprint
    # the same bytes elsewhere are the same run (a moved project reuses its results)
    assert first.fingerprint == parse_scene(raw(), base=DEMOS).fingerprint
    assert "path" not in first.physics()["microscale"]
    assert first.physics()["microscale"]["parameters"] == {"G": G, "nu": NU}
    softer = raw()
    softer["microscale"]["parameters"]["G"] = 0.2
    assert parse_scene(softer, base=tmp_path).fingerprint != first.fingerprint
    plugin.write_text(plugin.read_text() + "\n# an edit\n")
    edited = parse_scene(raw(), base=tmp_path)
    assert edited.microscale.source_digest != first.microscale.source_digest
    assert edited.fingerprint != first.fingerprint


#: a plug-in split over two files: the callable's file imports its law from a neighbour
HELPER = """SCALE = {scale}


def scaled(G):
    return SCALE * G
"""
SPLIT_PLUGIN = """import json

import numpy as np

from fenicsfiber.networks.fiber_law import fiber_force
from {helper} import scaled


def make(points, G=1.0):
    return scaled(np.float64(G)), fiber_force, json
"""


def split_plugin(folder, scale=1.0):
    """The two files in ``folder``; the helper's module name is new to this process."""
    helper = f"plugin_helper_{uuid.uuid4().hex}"
    (folder / f"{helper}.py").write_text(HELPER.format(scale=scale))
    (folder / "split.py").write_text(SPLIT_PLUGIN.format(helper=helper))
    return helper


def test_the_modules_a_plugin_imports_beside_it_are_in_its_spec(tmp_path):
    """The helper imports though its folder was on no search path, and is the only module
    listed: installed packages (numpy), the standard library (json) and this package are
    the environment's."""
    helper = split_plugin(tmp_path)
    spec = parse_scene({**raw(), "microscale": {"model": "split.py:make"}}, base=tmp_path).microscale
    assert list(spec.imports) == [helper]
    assert spec.factory()(None)[0] == 1.0
    assert spec.imports[helper] == hashlib.sha256((tmp_path / f"{helper}.py").read_bytes()).hexdigest()[:16]


def test_a_plugin_global_whose_attributes_raise_is_no_import(tmp_path):
    """A lazy proxy in a plug-in's globals (every attribute lookup raises) names no module:
    the scene parses."""
    (tmp_path / "lazy.py").write_text("class Lazy:\n    def __getattribute__(self, name):\n"
                                      "        raise RuntimeError('not loaded')\n\n\nproxy = Lazy()\n\n\n"
                                      "def make(points):\n    return None\n")
    spec = parse_scene({**raw(), "microscale": {"model": "lazy.py:make"}}, base=tmp_path).microscale
    assert spec.imports == {}


FRESH_FINGERPRINT = """import json, sys, tomllib
import mpi4py.MPI
from fenicsfiber.scenes import parse_scene
raw = tomllib.loads(open(sys.argv[1]).read())
raw["microscale"] = {"model": "split.py:make"}
print(parse_scene(raw, base=sys.argv[2]).fingerprint)
"""


def test_an_edit_of_a_file_the_plugin_imports_changes_the_fingerprint(tmp_path):
    """What a later process sees: the same files give the same fingerprint, an edit of the
    helper alone (the plug-in's own file unchanged) another one, so a saved run is not
    reused."""
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("starts fresh processes; one rank's check is enough")

    def fingerprint():
        done = subprocess.run([sys.executable, "-c", FRESH_FINGERPRINT, str(PLUGIN), str(tmp_path)],
                              capture_output=True, text=True, timeout=120, env=clean_env())
        assert done.returncode == 0, done.stderr
        return done.stdout.strip()

    helper = split_plugin(tmp_path)
    first = fingerprint()
    assert fingerprint() == first
    (tmp_path / f"{helper}.py").write_text(HELPER.format(scale=2.0))
    assert fingerprint() != first


@pytest.mark.parametrize("section, match", [
    (None, r"missing section \[microscale\]"),
    ({"model": "plugin_microscale_model.py"}, "microscale.model must be \"file.py:callable\""),
    ({"model": "plugin_microscale_model.py:neo_hookean", "seed": 1}, r"microscale: unknown key\(s\) \['seed'\]"),
    ({"model": "absent.py:model"}, "microscale.model: cannot read .*absent.py"),
    ({"model": "plugin_microscale_model.py:absent"}, "has no callable 'absent'"),
    ({"model": "plugin_microscale_model.py:neo_hookean", "parameters": {"E": 1.0}},
     "microscale.parameters: .*'E'"),
    ({"model": "plugin_microscale_model.py:neo_hookean", "parameters": 3}, "microscale.parameters must be a table"),
    ({"model": "plugin_microscale_model.py:neo_hookean", "parameters": {"G": datetime.date(2026, 12, 21)}},
     "microscale.parameters.G must be a number, string, boolean"),
    ({"model": "broken.py:model"}, "microscale.model: running .*broken.py failed: ZeroDivisionError"),
])
def test_a_bad_microscale_section_names_the_field(tmp_path, section, match):
    (tmp_path / "broken.py").write_text("1 / 0\n")
    (tmp_path / "plugin_microscale_model.py").write_bytes((DEMOS / "plugin_microscale_model.py").read_bytes())
    scene = raw()
    if section is None:
        del scene["microscale"]
    else:
        scene["microscale"] = section
    with pytest.raises(SceneError, match=match):
        parse_scene(scene, base=tmp_path)


def test_only_a_microscale_scene_takes_the_section_and_volumetric_rule_needs_a_matrix():
    continuum = tomllib.loads((DEMOS / "continuum_sweep.toml").read_text())
    continuum["microscale"] = raw()["microscale"]
    with pytest.raises(SceneError, match=r"\[microscale\] is only for model = 'microscale'"):
        parse_scene(continuum)
    with pytest.raises(SceneError, match="solver.volumetric_integration: this scene has no \\[material\\]"):
        load_scene(PLUGIN, {"solver.volumetric_integration": "reduced"})
    # with a matrix it is the matrix's rule, and full integration of ν ≥ 0.499 is refused (locking)
    with_matrix = raw()
    with_matrix["material"] = {"type": "neo_hookean", "G": 0.01, "nu": 0.4999}
    with pytest.raises(SceneError, match="locks"):
        parse_scene(with_matrix, base=DEMOS)


@pytest.mark.parametrize("callable_, match", [
    ("not_a_model", "returned an object of type 'object', which is no MicroscaleModel"),
    ("too_few", r"returned a model at (\d+) points; this rank has \d+"),
    ("refuses", r"refuses\(…\) raised ValueError: G must be > 0 kPa, got -1"),
])
def test_a_plugin_that_builds_no_model_is_refused_by_name(callable_, match):
    scene = {"name": "bad", "model": "microscale", "microscale": {"model": f"microscale_plugins.py:{callable_}"},
             "geometry": {"size": 1.0, "cells": 2}, "loading": {"type": "simple_shear", "max_shear_strain": 0.1},
             "output": {"metrics": False, "pictures": False}}
    if callable_ == "refuses":
        scene["microscale"]["parameters"] = {"G": -1.0}
    with pytest.raises(SceneError, match=match):
        run_scene(parse_scene(scene, base=PLUGINS), progress=False)


def plugin_scene(shared_tmp, model=None, parameters=None):
    """The demo scene on the coarse gel in 4 steps, a checkpoint after each, with another
    plug-in (from tests/microscale_plugins.py) if ``model`` is given."""
    plugin = raw()
    if model is not None:
        plugin["microscale"] = {"model": f"microscale_plugins.py:{model}",
                                "parameters": {**plugin["microscale"]["parameters"], **(parameters or {})}}
    return parse_scene(plugin, {**FAST, "loading.steps": 4, "output.checkpoint_every": 1,
                                "output.directory": str(shared_tmp)}, base=DEMOS if model is None else PLUGINS)


@pytest.mark.parametrize("model", [None, "Softening"])
def test_a_restartable_plugin_resumes_exactly(shared_tmp, monkeypatch, model):
    """The demo's model (its state: the committed F) and one whose state changes the
    stress (Softening: without its restored I₁max the resumed run would be stiffer)."""
    scene = plugin_scene(shared_tmp, model, {"a": 2.0} if model else None)
    reference = run_traction(scene, progress=False)
    if model is not None:  # the state matters: softer than the same law without it
        plain = run_traction(plugin_scene(shared_tmp, model, {"a": 0.0}), progress=False)
        assert reference["fa_displacement_mean_um"] > 1.05 * plain["fa_displacement_mean_um"]
    stop_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run_traction(scene, progress=False)
    assert MPI.COMM_WORLD.bcast((shared_tmp / "plugin_h10.checkpoint" / "points.0.npz").exists())
    monkeypatch.undo()
    resumed = run_traction(scene, progress=False, resume=True)
    assert resumed["resumed_from_load_factor"] == 0.5
    for key in (*COMPARED, "newton_iterations", "microscale_evaluations", "microscale_iterations"):
        assert abs(resumed[key] - reference[key]) <= 1e-12 * abs(reference[key]), key


def test_a_plugin_without_restart_runs_without_checkpoints_and_says_so(shared_tmp, monkeypatch, caplog):
    scene = plugin_scene(shared_tmp, "Forgetful")
    reference = run_traction(scene, progress=False)
    if MPI.COMM_WORLD.rank == 0:
        assert "no checkpoints for this run: its MicroscaleStress is no RestartableMaterial" in caplog.text
    stop_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run_traction(scene, progress=False)
    assert not MPI.COMM_WORLD.bcast((shared_tmp / "plugin_h10.checkpoint").exists())
    monkeypatch.undo()
    resumed = run_traction(scene, progress=False, resume=True)  # from the start: nothing to resume
    assert resumed["resumed_from_load_factor"] == 0
    for key in (*COMPARED, "newton_iterations"):
        assert abs(resumed[key] - reference[key]) <= 1e-12 * abs(reference[key]), key


def test_cli_sweeps_the_demo_scene_from_another_folder(tmp_path):
    """The plug-in file is found beside the scene, not in the working folder; a bad one
    ends the command with the scene error's exit code, naming the field."""
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("starts its own run from rank 0")
    sets = [item for key, value in FAST.items() for item in ("--set", f"{key}={str(value).lower()}")]
    done = subprocess.run([sys.executable, "-m", "fenicsfiber", "sweep", str(PLUGIN), "--quiet", "--thickness", "10",
                           "30", *sets], capture_output=True, text=True, timeout=600, cwd=tmp_path, env=clean_env())
    assert done.returncode == 0, done.stderr
    rows = json.loads((tmp_path / "results" / "plugin_sweep" / "sweep.json").read_text())["runs"]
    # a thicker gel is softer
    assert rows[1]["fa_displacement_mean_um"] > rows[0]["fa_displacement_mean_um"] > 0
    done = subprocess.run([sys.executable, "-m", "fenicsfiber", "run", str(PLUGIN), "--set",
                           "microscale.model='absent.py:f'"], capture_output=True, text=True, timeout=600,
                          cwd=tmp_path, env=clean_env())
    assert done.returncode == 2 and "microscale.model: cannot read" in done.stderr


@pytest.mark.parametrize("weighting, max_strain, min_strain", [("relative", None, None), ("absolute", None, None),
                                                               ("relative", 0.2, None), ("relative", None, 0.4)])
def test_fit_of_a_plugin_parameter_is_the_least_squares_modulus(shared_tmp, weighting, max_strain, min_strain):
    """The plug-in's shear stress is G γ: the misfit Σ w (G γ − τ)² is least at
    G = Σ w γ τ / Σ w γ² (w = 1/τ² relative, 1 absolute, 0 outside min_strain–max_strain),
    which the search, that knows nothing of the law, must find."""
    scene = load_scene(SHEAR, {"loading.steps": 5, "output.directory": str(shared_tmp), "output.pictures": False})
    result = fit_plugin_parameter(scene, "G", weighting=weighting, max_strain=max_strain, min_strain=min_strain)
    gamma, tau = np.array(SHEAR_TARGET).T
    used = (gamma <= (max_strain or 1.0) + 1e-12) & (gamma >= (min_strain or 0.0) - 1e-12)
    w = (1 / tau**2 if weighting == "relative" else np.ones_like(tau)) * used
    expected = np.sum(w * gamma * tau) / np.sum(w * gamma**2) * 1e-3  # Pa → kPa
    assert result["value"] == pytest.approx(expected, rel=1e-6)
    assert result["fitted_up_to_strain"] == (max_strain or 0.5) and result["trial_runs"] == len(result["trials"])
    assert result["fitted_from_strain"] == (min_strain or 0.1)
    assert np.allclose(result["fitted_stress_Pa"], result["value"] * gamma * 1e3, rtol=1e-9)
    if MPI.COMM_WORLD.rank == 0:
        saved = json.loads((shared_tmp / "plugin_shear_fit" / "fit.json").read_text())
        assert saved["value"] == result["value"] and saved["parameter"] == "G"
        assert saved["scene_fingerprint"] == scene.fingerprint and "sources" in saved["code_version"]


def test_the_demo_traction_scene_uses_the_fitted_modulus(shared_tmp):
    """demos/plugin_traction.toml's G is what the shear fit of demos/plugin_shear.toml
    gives (to its 4 digits), as the paper's parameters come from the shear curve only."""
    scene = load_scene(SHEAR, {"output.directory": str(shared_tmp), "output.pictures": False})
    assert fit_plugin_parameter(scene, "G")["value"] == pytest.approx(G, abs=5e-5)


@pytest.mark.parametrize("path, parameter, match", [
    (SHEAR, "E", r"--parameter must name one of the scene's microscale.parameters \['G', 'nu'\], got 'E'"),
    (SHEAR, None, "--parameter must name one of"),
    (PLUGIN, "G", "needs a plug-in model .* with loading.type = 'simple_shear'"),
    (REPO / "demos" / "yeoh_shear.toml", "G", "needs a plug-in model"),
])
def test_fit_of_a_plugin_parameter_names_what_is_wrong(path, parameter, match):
    with pytest.raises(SceneError, match=match):
        fit_plugin_parameter(load_scene(path), parameter)
    zero = raw(SHEAR)
    zero["microscale"]["parameters"]["G"] = 0.0
    with pytest.raises(SceneError, match=r"microscale.parameters.G \(the search's start\) must be a number > 0"):
        fit_plugin_parameter(parse_scene(zero, base=DEMOS), "G")


def test_cli_fits_a_plugin_parameter(tmp_path):
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("starts its own run from rank 0")
    fit = [sys.executable, "-m", "fenicsfiber", "fit", "--set", "output.pictures=false", "--set",
           f"output.directory='{tmp_path}'"]
    done = subprocess.run([*fit, str(SHEAR), "--parameter", "G"], capture_output=True, text=True, timeout=600,
                          cwd=tmp_path, env=clean_env())
    assert done.returncode == 0, done.stderr
    assert "microscale.parameters.G = 0.3096" in done.stdout
    done = subprocess.run([*fit, str(REPO / "demos" / "yeoh_shear.toml"), "--parameter", "G"], capture_output=True,
                          text=True, timeout=600, cwd=tmp_path, env=clean_env())
    assert done.returncode == 2 and "--parameter is for plug-in scenes" in done.stderr


def test_compare_and_report_take_a_plugin_scene(shared_tmp):
    from fenicsfiber.scenes.comparison import run_comparison
    from fenicsfiber.scenes.report import write_report

    common = {**FAST, "output.directory": str(shared_tmp)}
    scenes = [load_scene(PLUGIN, common), load_scene(REPO / "demos" / "continuum_sweep.toml", common)]
    summary = run_comparison(scenes, [10.0, 30.0], progress=False)
    plugin = summary["models"]["plugin"]
    assert plugin["model"] == "microscale" and isinstance(plugin["runs"][0]["kernel_imbalance"], float)
    # the paper has no numbers for a plug-in: its columns stay empty, the continuum's do not
    assert plugin["runs"][0]["delta_alpha_top_elements_to_fa_end"] is None
    page = write_report(scenes, [10.0, 30.0])
    if MPI.COMM_WORLD.rank == 0:
        text = page.read_text()
        assert f"<td>plugin_microscale_model.py:neo_hookean: G (as given)</td><td>{G:g}</td>" in text


def test_a_trial_value_that_cannot_be_sheared_is_named(monkeypatch):
    """A trial run that does not converge ends the fit with the value that failed."""
    from fenicsfiber.errors import ConvergenceError
    from fenicsfiber.scenes import fit

    def no_convergence(scene, comm, progress):
        raise ConvergenceError("Newton did not converge at load factor 0.5", 0.4)

    monkeypatch.setattr(fit, "run_shear", no_convergence)
    scene = load_scene(SHEAR, {"output.pictures": False})
    with pytest.raises(ConvergenceError, match=r"shear run at microscale.parameters.G = [0-9.]+ failed: Newton did not") as err:
        fit_plugin_parameter(scene, "G")
    assert err.value.last_converged_load == 0.4


@pytest.mark.parametrize("fault, message", [
    ("plane", r"Faulty.evaluate returned τ of shape \(\d+, 2, 2\), expected \(\d+, 3, 3\)"),
    ("none", r"Faulty.evaluate returned None, expected the tuple"),
    ("raises", r"Faulty.evaluate raised ValueError: the law's table ends at stretch 1.001 \(at .*microscale_plugins.py:\d+"),
])
def test_a_plugin_that_breaks_its_contract_is_named_with_exit_2(tmp_path, fault, message):
    """Its error came out as `internal error: Error: error code 101` after two tracebacks,
    status.json keeping only PETSc's stack."""
    if MPI.COMM_WORLD.rank != 0:
        pytest.skip("starts its own run from rank 0")
    import re

    args = [sys.executable, "-m", "fenicsfiber", "run", str(PLUGIN), "--quiet", "--set", f"output.directory='{tmp_path}'",
            "--set", f"microscale.model='{PLUGINS / 'microscale_plugins.py'}:Faulty'",
            "--set", f"microscale.parameters.fault='{fault}'"]
    for key, value in FAST.items():
        args += ["--set", f"{key}={str(value).lower()}"]
    done = subprocess.run(args, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=clean_env())
    assert done.returncode == 2, done.stderr
    assert re.search(message, done.stderr) and "Traceback" not in done.stderr and "error code" not in done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    status = json.loads((tmp_path / "plugin_h10.failed" / "status.json").read_text())
    assert re.search(message, status["message"])
