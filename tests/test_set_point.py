"""Set-point loading (fenicsfiber.problem.set_point, set_points, feedback): the force a
cell needs to hold a quantity, checked against force-controlled runs at that force,
finite differences of each quantity, the path integral's order, and resume."""

import json
import tomllib

import numpy as np
import pytest
from mpi4py import MPI

from conftest import REPO, stop_after
from fenicsfiber.errors import SceneError
from fenicsfiber.scenes.schema import parse_scene
from fenicsfiber.scenes.runner import run_traction

SWEEP = REPO / "demos" / "continuum_sweep.toml"
DELAUNAY = REPO / "demos" / "delaunay_traction.toml"
COARSE = {"geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "output.pictures": False, "output.xdmf": False}
FIBER_SMALL = {**COARSE, "geometry.thickness": 5.0, "network.count": 6}
#: what a set-point run and the force-controlled run at its force must agree in
METRICS = ("fa_displacement_mean_um", "fa_principal_stress_gauss_mean_Pa", "top_displacement_max_um",
           "effective_stiffness_kPa", "depth_u_above_threshold_um")


def scene_of(path, loading, directory, overrides=None, name="sp"):
    raw = tomllib.loads(path.read_text())
    raw["loading"] = loading
    return parse_scene(raw, {**COARSE, "output.directory": str(directory), "name": name, **(overrides or {})})


def relative(a, b):
    return abs(a - b) / abs(b)


def serial_check():
    """A check of the path, not of the partition: run by the serial suite (the ranks'
    agreement is test_one_and_two_ranks_agree's)."""
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("a check of the load path, run by the serial suite")


def test_linear_regime_force_is_that_of_the_linear_response(shared_tmp):
    """ū_FA = 1e-4 µm: the force-controlled run at f* moves the FA by 1e-4 µm to 1e-8, and
    f* is the linear response's 1e-4·f/ū_FA of a run at a tenth of that force (to the
    nonlinearity at that strain, ~1e-4)."""
    exact = {"preset": "paper", "loading.steps": 2}
    held = run_traction(scene_of(SWEEP, {"type": "set_point", "set_point": "fa_displacement", "target": 1e-4},
                                 shared_tmp, exact), progress=False)
    force = held["set_point_force_nN"]
    given = run_traction(scene_of(SWEEP, {"type": "focal_adhesion", "total_force": force}, shared_tmp, exact,
                                  name="given"), progress=False)
    assert relative(given["fa_displacement_mean_um"], 1e-4) <= 1e-8
    small = run_traction(scene_of(SWEEP, {"type": "focal_adhesion", "total_force": force / 10}, shared_tmp, exact,
                                  name="small"), progress=False)
    assert relative(force, 1e-4 * (force / 10) / small["fa_displacement_mean_um"]) <= 1e-3


@pytest.mark.parametrize("set_point, target", [("fa_displacement", 1.5), ("fa_stress", 150.0)])
def test_force_controlled_run_at_the_found_force_reproduces_it(shared_tmp, set_point, target):
    """Continuum, nonlinear (ū_FA 1.5 µm: strains ~0.3): the force-controlled run at f*
    has the set point at its target and every metric of the set-point run, to 1e-8."""
    exact = {"preset": "paper", "loading.steps": 5}
    held = run_traction(scene_of(SWEEP, {"type": "set_point", "set_point": set_point, "target": target},
                                 shared_tmp, exact), progress=False)
    assert held["set_point_value"] == pytest.approx(target, rel=1e-9)
    given = run_traction(scene_of(SWEEP, {"type": "focal_adhesion", "total_force": held["set_point_force_nN"]},
                                  shared_tmp, exact, name="given"), progress=False)
    measured = {"fa_displacement": "fa_displacement_mean_um", "fa_stress": "fa_principal_stress_gauss_mean_Pa"}
    assert relative(given[measured[set_point]], target) <= 1e-8
    for key in METRICS:
        assert relative(held[key], given[key]) <= 1e-8, key
    assert held["stiffness_sensed"] == pytest.approx(held["set_point_force_nN"] / target, rel=1e-15)


def test_work_set_point_converges_at_second_order_in_the_step(shared_tmp):
    """The work is the trapezoidal path integral: the force that does a given work changes
    between 5, 10 and 20 steps by a ratio near 4 (second order), and the force-controlled run at f* with
    the same steps does that work to the same order."""
    serial_check()
    forces = []
    for steps in (5, 10, 20):
        scene = scene_of(SWEEP, {"type": "set_point", "set_point": "work", "target": 4.0, "steps": steps},
                         shared_tmp, {"preset": "paper"}, name=f"work{steps}")
        run = run_traction(scene, progress=False)
        assert run["set_point_value"] == pytest.approx(4.0, rel=1e-9)
        assert run["cell_work_nN_um"] == pytest.approx(4.0, rel=1e-9)
        forces.append(run["set_point_force_nN"])
    ratio = (forces[0] - forces[1]) / (forces[1] - forces[2])
    assert 3.0 <= ratio <= 5.0  # first order would give 2, third 8 (measured 3.24: not yet asymptotic)
    given = run_traction(scene_of(SWEEP, {"type": "focal_adhesion", "total_force": forces[-1], "steps": 20},
                                  shared_tmp, {"preset": "paper"}, name="given"), progress=False)
    assert relative(given["cell_work_nN_um"], 4.0) <= 2 * abs(forces[1] - forces[2]) / forces[2]


def test_fiber_model_reproduced_to_its_tolerance(shared_tmp):
    """Delaunay (default preset, macro snes_rtol 1e-4): the force-controlled run at f*
    reproduces ū_FA to that tolerance's order (measured 1e-9; bound 1e-4)."""
    held = run_traction(scene_of(DELAUNAY, {"type": "set_point", "set_point": "fa_displacement", "target": 1.0,
                                            "steps": 3}, shared_tmp, FIBER_SMALL), progress=False)
    assert relative(held["set_point_value"], 1.0) <= 1e-4
    given = run_traction(scene_of(DELAUNAY, {"type": "focal_adhesion", "total_force": held["set_point_force_nN"],
                                             "steps": 3}, shared_tmp, FIBER_SMALL, name="given"), progress=False)
    assert relative(given["fa_displacement_mean_um"], 1.0) <= 1e-4
    assert relative(given["fa_principal_stress_gauss_mean_Pa"], held["fa_principal_stress_gauss_mean_Pa"]) <= 1e-4


def test_one_and_two_ranks_agree(shared_tmp):
    """On the world communicator and on each rank alone: the same force to 1e-12."""
    if MPI.COMM_WORLD.size == 1:
        pytest.skip("compares a run on every rank with one on each alone: run under mpirun -n 2")
    loading = {"type": "set_point", "set_point": "fa_displacement", "target": 1.0, "steps": 3}
    world = run_traction(scene_of(SWEEP, loading, shared_tmp, {"preset": "paper"}), progress=False)
    alone_dir = shared_tmp / f"rank{MPI.COMM_WORLD.rank}"
    alone = run_traction(scene_of(SWEEP, loading, alone_dir, {"preset": "paper"}), MPI.COMM_SELF, progress=False)
    assert relative(world["set_point_force_nN"], alone["set_point_force_nN"]) <= 1e-12


def test_resumed_set_point_run_equals_the_uninterrupted_one(shared_tmp, monkeypatch):
    """The force and the work accumulated so far are part of the checkpoint."""
    loading = {"type": "set_point", "set_point": "work", "target": 3.0, "steps": 5}
    scene = scene_of(SWEEP, loading, shared_tmp, {"output.checkpoint_every": 1})
    reference = run_traction(scene, progress=False)
    stop_after(monkeypatch, 3)
    with pytest.raises(KeyboardInterrupt):
        run_traction(scene, progress=False)
    if MPI.COMM_WORLD.rank == 0:
        saved = json.loads((shared_tmp / "sp_h10.checkpoint" / "checkpoint.json").read_text())
        assert saved["extra"]["control"]["force"] > 0.0 and saved["extra"]["control"]["set_point"]["work"] > 0.0
    monkeypatch.undo()
    resumed = run_traction(scene, progress=False, resume=True)
    assert resumed["resumed_from_load_factor"] == pytest.approx(0.6)
    for key in ("set_point_force_nN", "cell_work_nN_um", *METRICS):
        assert relative(resumed[key], reference[key]) <= 1e-12, key


def test_feedback_settles_at_the_set_point_force(shared_tmp):
    """df/dt = k(1 − g/g*): the force settles at the static set point's f* (its fixed
    point), without overshoot at a time step below the stability limit."""
    static = run_traction(scene_of(SWEEP, {"type": "set_point", "set_point": "fa_displacement", "target": 1.0,
                                           "steps": 3}, shared_tmp, {"preset": "paper"}), progress=False)
    # g' ≈ 1/3 µm/nN here: Δt·k·g'/g* = 0.5
    feedback = {"type": "feedback", "set_point": "fa_displacement", "target": 1.0, "rate": 1.5, "time_step": 1.0,
                "duration": 40.0, "tolerance": 1e-6}
    run = run_traction(scene_of(SWEEP, feedback, shared_tmp, {"preset": "paper"}, name="fb"), progress=False)
    assert run["feedback_met_at_s"] is not None and not run["feedback_overshoot"]
    assert relative(run["cell_force_nN"], static["set_point_force_nN"]) <= 1e-5
    if MPI.COMM_WORLD.rank == 0:
        rows = (shared_tmp / "fb_h10" / "feedback.csv").read_text().splitlines()
        assert len(rows) == 1 + 41 and rows[0] == "time_s,force_nN,set_point_value"


@pytest.mark.parametrize("name", ["fa_displacement", "work", "fa_stress"])
def test_each_set_point_derivative_matches_finite_differences(comm, name):
    """g'(u, λ)[w, μ] against central differences of g at a loaded state, on a continuum
    and the Delaunay networks (whose stress change comes from their stored tangent)."""
    from fenicsfiber.mesh import build_gel_mesh
    from fenicsfiber.problem.hyperelastic import HyperelasticProblem
    from fenicsfiber.problem.loads import gel_traction
    from fenicsfiber.problem.set_points import set_point_on_gel
    from fenicsfiber.scenes.runner import build_material

    for path, overrides in ((SWEEP, {}), (DELAUNAY, FIBER_SMALL)):
        scene = scene_of(path, {"type": "focal_adhesion", "total_force": 6.0}, ".", overrides)
        gel = build_gel_mesh(scene.geometry, comm)
        dirichlet, loads = gel_traction(gel, 1.0)
        problem = HyperelasticProblem(gel.mesh, build_material(scene, gel.mesh), dirichlet, loads, scene.solver)
        X = problem.V.tabulate_dof_coordinates()
        state = np.column_stack([-0.05 * X[:, 1] * np.sin(X[:, 0] / 7), 0.02 * X[:, 0] * np.cos(X[:, 1] / 5),
                                 0.0 * X[:, 0]]) / gel.geometry.thickness
        direction = np.column_stack([0.03 * np.cos(X[:, 1] / 3), -0.02 * np.sin(X[:, 0] / 4), 0.01 + 0 * X[:, 0]])
        g = set_point_on_gel(name, problem, gel)
        w = problem.u.x.petsc_vec.duplicate()
        w.array[:] = direction.ravel()[:len(w.array)]
        load, dload, h = 2.0, 0.7, 1e-6

        def value(t):
            problem.u.x.array[:] = (state + t * direction).ravel()
            problem.internal_force().destroy()  # updates a quadrature-point material at u
            return g.value(problem.u.x.petsc_vec, load + t * dload)

        difference = (value(h) - value(-h)) / (2 * h)
        value(0.0)
        exact = g.derivative(problem.u.x.petsc_vec, load, w, dload)
        assert relative(exact, difference) <= 1e-6, (path.name, exact, difference)
        problem.destroy()


@pytest.mark.parametrize("loading, message", [
    ({"type": "set_point", "set_point": "fa_displacement", "target": 0.0}, "loading.target (µm) must be > 0"),
    ({"type": "set_point", "set_point": "work", "target": -2.0}, "loading.target (nN·µm) must be > 0"),
    ({"type": "set_point", "set_point": "fa_displacement", "target": 9.0}, "must be < geometry.fa_start = 9"),
    ({"type": "set_point", "set_point": "energy", "target": 1.0}, "loading.set_point"),
    ({"type": "set_point", "target": 1.0}, "missing field(s) loading.set_point"),
    ({"type": "set_point", "set_point": "work", "target": 1.0, "total_force": 6.0}, "unknown key(s) ['total_force']"),
    ({"type": "feedback", "set_point": "work", "target": 1.0, "rate": 1.0, "time_step": 2.0, "duration": 3.0},
     "whole number of loading.time_step"),
])
def test_bad_set_points_are_refused_before_anything_runs(tmp_path, loading, message):
    with pytest.raises(SceneError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")
                       .replace("]", r"\]")):
        scene_of(SWEEP, loading, tmp_path)
    assert not any(tmp_path.iterdir())


def test_a_work_set_point_on_a_shear_scene_is_refused(tmp_path):
    raw = tomllib.loads((REPO / "demos" / "yeoh_shear.toml").read_text())
    raw["loading"].update({"set_point": "work", "target": 1.0})
    with pytest.raises(SceneError, match="need a cell.s force"):
        parse_scene(raw, {"output.directory": str(tmp_path)})


def test_comparison_and_report_give_the_set_point_section(shared_tmp):
    """A set-point scene beside a force-controlled one: the table gives f* per thickness
    with the given-force K_eff of the same model, and the report a section with both."""
    from fenicsfiber.scenes import load_scene
    from fenicsfiber.scenes.comparison import run_comparison
    from fenicsfiber.scenes.report import write_report

    out = {**COARSE, "output.directory": str(shared_tmp), "loading.steps": 3}
    given = load_scene(SWEEP, out)
    held = load_scene(REPO / "demos" / "set_point_sweep.toml", out)
    summary = run_comparison([given, held], [10.0, 30.0], progress=False)
    rows = summary["models"]["set_point"]["runs"]
    forces = [r["set_point_force_nN"] for r in rows]
    assert forces[1] < forces[0]  # a thicker gel is softer: less force for the same ū_FA
    for row, reference in zip(rows, summary["models"]["continuum"]["runs"]):
        assert row["force_controlled_stiffness_kPa"] == reference["effective_stiffness_kPa"]
        assert row["fa_displacement_mean_um"] == pytest.approx(1.0, rel=1e-4)
    assert "fa_displacement_rise" not in summary["models"]["set_point"]  # ū_FA is held, not measured
    page = write_report([given, held], [10.0, 30.0])
    if MPI.COMM_WORLD.rank == 0:
        text = page.read_text()
        assert "the force a set point needs" in text
        assert f"{forces[0]:.3g}" in text and (page.parent / "set_point_force.png").stat().st_size > 0


def test_displacement_control_stops_where_force_control_does_at_30x_the_force(shared_tmp):
    """At 30× the cell force the coarse continuum gel stops under force control at about
    102 nN. Displacement control is not stopped by a limit point of the force: the force
    keeps rising with ū_FA. It stops at the same state, elements between the cell's centre
    and the FA crushed to det F ≈ 0.17, and says so with the force and ū_FA reached."""
    import re

    from fenicsfiber.errors import ConvergenceError

    serial_check()
    with pytest.raises(ConvergenceError) as given:
        run_traction(scene_of(SWEEP, {"type": "focal_adhesion", "total_force": 180.0}, shared_tmp, name="given"),
                     progress=False)
    stopped_force = float(re.search(r"cell force reached: ([\d.]+) of 180", str(given.value)).group(1))
    with pytest.raises(ConvergenceError) as held:
        run_traction(scene_of(SWEEP, {"type": "set_point", "set_point": "fa_displacement", "target": 8.95,
                                      "steps": 24}, shared_tmp), progress=False)
    message = str(held.value)
    assert "elements crushed" in message
    reached = re.search(r"set point reached: fa_displacement ([\d.]+) of 8.95 µm, at a cell force of ([\d.]+) nN",
                        message)
    assert 8.0 < float(reached.group(1)) < 8.95
    assert float(reached.group(2)) == pytest.approx(stopped_force, rel=0.02)
