"""demos/affine_fibers.py: the affine limit of the fiber networks as a plug-in model.

Checked against what affine central-force networks must do whatever the code: the
tangent is the stress's derivative, the stress is objective, the small-strain response
is isotropic with Lamé λ = μ = φ Ef·Af / (15 A_f) (the Cauchy relation), so the gel in
the linear regime is the linear-elastic continuum of those moduli plus the matrix's; and
fitted to the shear curve the affine bound needs less Ef·Af than the relaxing networks."""

import sys
import tomllib

import numpy as np
import pytest
from conftest import REPO, central_difference
from mpi4py import MPI

from fenicsfiber.networks.fiber_law import FiberParameters
from fenicsfiber.scenes import load_scene, parse_scene
from fenicsfiber.scenes.fit import fit_plugin_parameter
from fenicsfiber.scenes.runner import run_traction

sys.path.insert(0, str(REPO / "demos"))
from affine_fibers import AffineFibers  # noqa: E402

TRACTION, SHEAR = REPO / "demos" / "affine_traction.toml", REPO / "demos" / "affine_shear.toml"
FIBERS = FiberParameters(EfAf=6.0, B=3.0, volume_fraction=0.005, fiber_radius=0.05)
MU = FIBERS.volume_fraction * FIBERS.EfAf / (15 * FIBERS.fiber_area)  # kPa


def random_F(count, size, seed=1):
    return np.eye(3) + size * np.random.default_rng(seed).standard_normal((count, 3, 3))


def test_tangent_is_the_derivative_of_the_stress():
    model = AffineFibers(5, FIBERS, 200)
    F = random_F(5, 0.3)
    tau, dtau, _ = model.evaluate(F)
    fd = central_difference(lambda F: model.evaluate(F)[0], model, F, 1e-6)
    assert np.abs(fd - dtau).max() <= 1e-7 * np.abs(dtau).max()
    assert np.abs(tau - np.swapaxes(tau, 1, 2)).max() <= 1e-14 * np.abs(tau).max()


def test_stress_is_objective():
    model = AffineFibers(4, FIBERS, 200)
    F = random_F(4, 0.3, seed=2)
    Q, _ = np.linalg.qr(np.random.default_rng(3).standard_normal((3, 3)))
    R = Q * np.sign(np.linalg.det(Q))
    tau, rotated = model.evaluate(F)[0], model.evaluate(R @ F)[0]
    assert np.abs(rotated - R @ tau @ R.T).max() <= 1e-12 * np.abs(tau).max()


def test_small_strain_is_isotropic_with_the_cauchy_relation():
    """τ = λ tr(ε) I + 2μ ε with λ = μ (affine central forces), to the direction set's
    anisotropy (4000 directions: ~2e-4)."""
    eps = 1e-7 * random_F(6, 1.0, seed=4) - 1e-7 * np.eye(3)
    eps = 0.5 * (eps + np.swapaxes(eps, 1, 2))
    tau = AffineFibers(6, FIBERS, 4000).evaluate(np.eye(3) + eps)[0]
    trace = np.trace(eps, axis1=1, axis2=2)[:, None, None]
    linear = MU * trace * np.eye(3) + 2 * MU * eps
    assert np.abs(tau - linear).max() <= 1e-3 * np.abs(linear).max()


def test_gel_in_the_linear_regime_is_the_linear_elastic_twin(shared_tmp):
    """The traction scene at 1e-4 of its force against the continuum neo-Hookean of the
    affine network's moduli plus the matrix's (G = μ + G_m, λ = μ + λ_m), at the same rule."""
    overrides = {"geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "loading.steps": 1,
                 "loading.total_force": 6e-4, "solver.petsc_options.snes_rtol": 1e-10, "output.xdmf": False,
                 "output.pictures": False, "output.directory": str(shared_tmp)}
    scene = load_scene(TRACTION, {**overrides, "microscale.parameters.directions": 1000})
    fibers, matrix = scene.microscale.parameters, scene.material
    mu = fibers["volume_fraction"] * fibers["EfAf"] / (15 * np.pi * fibers["fiber_radius"] ** 2)
    G, lame = mu + matrix.G, mu + matrix.lame_lambda
    twin = tomllib.loads(TRACTION.read_text())
    del twin["microscale"]
    twin.update(name="twin", model="continuum", solver={"volumetric_integration": "full"},
                material={"type": "neo_hookean", "G": G, "nu": lame / (2 * (lame + G))})
    ours, theirs = run_traction(scene, progress=False), run_traction(parse_scene(twin, overrides), progress=False)
    for key in ("fa_displacement_mean_um", "fa_principal_stress_gauss_mean_Pa", "top_displacement_max_um"):
        assert abs(ours[key] - theirs[key]) <= 2e-3 * abs(theirs[key]), key


def test_the_traction_scene_takes_the_shear_fit_and_the_bound_needs_less_stiffness(tmp_path):
    scene = load_scene(SHEAR, {"output.directory": str(MPI.COMM_WORLD.bcast(str(tmp_path))),
                               "output.pictures": False})
    EfAf = fit_plugin_parameter(scene, "EfAf")["value"]
    assert EfAf == pytest.approx(load_scene(TRACTION).microscale.parameters["EfAf"], abs=5e-4)
    # the Delaunay networks (same B, φ, fibers and matrix) relax their crosslinks: softer at
    # equal Ef·Af, their fit needs more (demos/delaunay_shear.toml, from `fenicsfiber fit`)
    delaunay = load_scene(REPO / "demos" / "delaunay_shear.toml")
    assert delaunay.fibers.B == scene.microscale.parameters["B"] and EfAf < 0.95 * delaunay.fibers.EfAf


def test_the_boundary_term_of_the_affine_plugin_is_zero_and_changes_nothing(shared_tmp):
    """Every affine fiber follows F: the stress at the RVE boundary is the averaged one
    (s = σ), so Q = 0 and the run with the term is the run without it, bit for bit on one
    rank. (On several ranks a partitioned run is not bit-reproducible even against itself:
    two runs of one scene on 2 ranks differ in the last bits of σ1_FA and |u|max, measured;
    there the runs agree to that round-off.)"""
    overrides = {"geometry.fine_size": 1.5, "geometry.coarse_size": 8.0, "loading.steps": 2,
                 "output.xdmf": False, "output.pictures": False, "output.directory": str(shared_tmp)}
    runs = [run_traction(load_scene(TRACTION, {**overrides, "name": f"affine_term_{term}",
                                               "microscale.boundary_term": term}), progress=False)
            for term in (False, True)]
    without, with_term = runs
    assert with_term["boundary_term_fa_mean_kPa_per_um"] == 0.0
    assert with_term["stress_divergence_fa_mean_kPa_per_um"] > 0
    for key in ("fa_displacement_mean_um", "fa_principal_stress_nodal_mean_Pa", "top_displacement_max_um",
                "newton_iterations", "effective_stiffness_kPa"):
        if MPI.COMM_WORLD.size == 1:
            assert with_term[key] == without[key], key
        else:
            assert with_term[key] == pytest.approx(without[key], rel=1e-14, abs=0), key
