"""The network solver's accuracy knobs (SolverOptions): strain-scaled absolute tolerance,
the stress criterion, and the tether regularisation with its reported fallback."""

import numpy as np
import pytest

from conftest import RANK_FREE, central_difference, kirchhoff_of
from fenicsfiber.networks import FiberParameters
from fenicsfiber.networks.library import generate
from fenicsfiber.networks.model import CompiledLibrary, NetworkModel, SolverOptions

pytestmark = RANK_FREE

TIGHT = SolverOptions(rtol=1e-11, atol=1e-11, max_iterations=2000)


def fibers(B):
    return FiberParameters(EfAf=1.0, B=B, volume_fraction=0.01, fiber_radius=0.05)


@pytest.fixture(scope="module")
def growth():
    return CompiledLibrary(generate("growth", 4, seed=5)[0])


@pytest.fixture(scope="module")
def delaunay():
    return CompiledLibrary(generate("delaunay", 2, seed=5)[0])


def shear(gamma, n):
    F = np.tile(np.eye(3), (n, 1, 1))
    F[:, 0, 1] = gamma
    return F


def test_small_strain_stress_is_linear_down_to_tiny_strains(delaunay):
    """The absolute tolerance scales with the strain, so τ/γ is the same modulus at
    γ = 1e-8 as at 1e-5 (a fixed floor would accept the affine guess at tiny γ)."""
    moduli = []
    for gamma in (1e-8, 1e-6, 1e-5):
        model = NetworkModel(delaunay, fibers(3.0), np.arange(2))
        tau, _, _, report = model.solve(shear(gamma, 2))
        assert report.iterations.min() >= 1  # the affine guess is not accepted
        moduli.append(tau[:, 0, 1] / gamma)
    assert np.allclose(moduli[0], moduli[2], rtol=1e-4) and np.allclose(moduli[1], moduli[2], rtol=1e-5)


def test_stress_criterion_saves_steps_and_keeps_the_stress(growth):
    """Floppy growth networks: stop once a Newton step would move τ by < 1e-6, not
    after the near-mechanism residual has crept below the force tolerance."""
    F = shear(0.1, 4)
    steps = {}
    for name, options in (("force", SolverOptions(max_iterations=2000)),
                          ("stress", SolverOptions(stress_rtol=1e-6, max_iterations=2000))):
        model = NetworkModel(growth, fibers(0.2), np.arange(4), options)
        tau, _, _, report = model.solve(F)
        # the stress is that of an equilibrium: re-solving tightly from there moves it by < 1e-4
        tight = NetworkModel(growth, fibers(0.2), np.arange(4), TIGHT)
        tight.x[:], tight.F_last[:] = model.x, model.F_last
        tau_tight = tight.solve(F)[0]
        assert np.abs(tau - tau_tight).max() <= 1e-4 * np.abs(tau_tight).max()
        steps[name] = report.iterations.sum()
    assert steps["stress"] < steps["force"]


def test_tether_tangent_matches_finite_differences(growth):
    model = NetworkModel(growth, fibers(0.2), np.arange(4), SolverOptions(tether=1e-2, rtol=1e-11, atol=1e-11,
                                                                           max_iterations=2000))
    F = shear(0.2, 4)
    F[:, 1, 1] = 0.95
    tau, _, dtau, report = model.solve(F, tangent=True)
    model.commit()
    fd = central_difference(kirchhoff_of(model), model, F, 1e-6)
    assert report.converged.all() and np.isfinite(fd).all()
    assert np.abs(fd - dtau).max() <= 1e-5 * np.abs(dtau).max()


def test_tether_changes_the_stress_little_at_finite_strain(growth):
    F = shear(0.3, 4)
    plain = NetworkModel(growth, fibers(0.2), np.arange(4), SolverOptions(max_iterations=2000)).solve(F)[0]
    tethered = NetworkModel(growth, fibers(0.2), np.arange(4), SolverOptions(tether=1e-6, max_iterations=2000)).solve(F)[0]
    assert np.abs(tethered - plain).max() <= 1e-3 * np.abs(plain).max()


def test_fallback_tether_is_reported(growth):
    """Networks the plain solver gives up on (cold, tiny random strains: the equilibrium
    is not even unique there) are retried with the fallback tether and reported as
    regularised, with the stress the tethered model gives."""
    F = np.eye(3) + 1e-4 * np.random.default_rng(3).standard_normal((40, 3, 3))
    points = np.arange(40) % 4
    options = dict(max_iterations=20, predictor=False)
    plain = NetworkModel(growth, fibers(0.2), points, SolverOptions(**options)).solve(F, raise_on_failure=False)[3]
    assert plain.failures
    model = NetworkModel(growth, fibers(0.2), points, SolverOptions(fallback_tether=1e-2, **options))
    tau, _, _, report = model.solve(F)
    r = report.regularised
    assert r.any() and report.converged.all() and not r[plain.converged].any()
    # once regularised, a point goes straight to the tether (kept by commit, restored by rollback)
    assert np.array_equal(model.prefer_tether, r)
    model.rollback()
    assert not model.prefer_tether.any()
    model.solve(F)
    model.commit()
    again = model.solve(F * (1 + 1e-6))[3]
    assert again.regularised[r].all()  # no plain attempts first: only the tethered solve's steps
    assert again.iterations[r].max() < np.percentile(report.iterations[r], 50)
    direct = NetworkModel(growth, fibers(0.2), points, SolverOptions(tether=1e-2, max_iterations=2000, predictor=False))
    expected = direct.solve(F)[0]
    assert np.allclose(tau[r], expected[r], rtol=1e-5, atol=1e-6 * np.abs(expected[r]).max())


@pytest.mark.parametrize("field,value", [("tether", -1e-3), ("fallback_tether", 1.0), ("stress_rtol", 1.5)])
def test_bad_solver_options(field, value):
    with pytest.raises(ValueError, match=field):
        SolverOptions(**{field: value})


def test_failed_tethered_retry_escalates_the_tether(growth):
    """A tethered retry that fails too is repeated with a ten times stiffer tether (up to
    100×): every regularised point carries the stress of one of those tethered models,
    and with a tight iteration budget some need the stiffer ones."""
    F = np.eye(3) + 1e-4 * np.random.default_rng(3).standard_normal((40, 3, 3))
    points = np.arange(40) % 4
    options = dict(max_iterations=3, predictor=False)
    tau, _, _, report = NetworkModel(growth, fibers(0.2), points,
                                     SolverOptions(fallback_tether=1e-3, **options)).solve(F)
    assert report.converged.all() and report.regularised.any()
    matches = []
    for strength in (1e-3, 1e-2, 1e-1):
        direct = NetworkModel(growth, fibers(0.2), points,
                              SolverOptions(tether=strength, max_iterations=2000, predictor=False)).solve(F)[0]
        scale = np.abs(direct).reshape(40, -1).max(axis=1)
        matches.append(np.abs(tau - direct).reshape(40, -1).max(axis=1) <= 1e-5 * scale)
    matches = np.array(matches)[:, report.regularised]
    assert matches.any(axis=0).all()  # each is one of the tethered equilibria
    assert matches[1:].any()  # measured: 17 of 40 needed 1e-2 and 1 needed 1e-1


def test_limit_point_under_compression_is_passed_along_negative_curvature():
    """A Delaunay network anchored on all faces buckles at stretch ~0.704 in uniaxial
    compression.  There the modified-Hessian steps slide downhill in full steps for
    ever (residual 6e-3 after 15 000 steps before the negative-curvature step); a step
    along the exact Hessian's most negative curvature reaches the buckled equilibrium."""
    networks, _ = generate("delaunay", 17, seed=2016, points=64.0, margin=0.05, spacing=0.2)
    library = CompiledLibrary([networks[16]])
    model = NetworkModel(library, FiberParameters(EfAf=6.56, B=3.0, volume_fraction=0.005, fiber_radius=0.05),
                         np.arange(1))
    steps = []
    for s in np.arange(0.008, 0.4, 0.008):
        F = np.eye(3)[None].copy()
        F[0, 0, 0] = 1.0 - s
        _, _, _, report = model.solve(F, tangent=True, raise_on_failure=False)
        assert report.converged.all(), (1.0 - s, report.failures)
        steps.append(report.iterations[0])
        model.commit()
    assert max(steps) <= 60  # measured: 20 at the limit point (was 610 and a failure)


def dense_hessian(network, pos, fibers):
    """The exact network Hessian at node positions ``pos``, dense, from the fiber law."""
    from fenicsfiber.networks.energy_terms import FIBER_STATE, assemble
    from fenicsfiber.networks.symbolic import analyse

    pattern = analyse(network)
    g, A, A_mod = np.zeros(pattern.ndof), np.zeros(len(pattern.rowidx)), np.zeros(len(pattern.rowidx))
    assemble(pos, network.fibers.astype(np.int64), network.lengths, fibers.EfAf, fibers.B, pattern.node_dof,
             pattern.fiber_map, g, A, A_mod, np.empty((len(network.fibers), FIBER_STATE)))
    H = np.zeros((pattern.ndof, pattern.ndof))
    for j in range(pattern.ndof):
        H[pattern.rowidx[pattern.colptr[j]:pattern.colptr[j + 1]], j] = A[pattern.colptr[j]:pattern.colptr[j + 1]]
    return H + np.tril(H, -1).T


def test_converged_states_are_minima_not_saddles(growth):
    """Under compression floppy growth networks reach saddles (measured before: two
    eigenvalues −1.3e-7 of the largest, at stretch 0.9); the solver leaves them along
    negative curvature, counts the escapes, and every accepted state's Hessian has no
    eigenvalue below round-off (−1e-9 of the largest)."""
    from fenicsfiber.networks.model import deformed_positions

    params = fibers(0.2)
    model = NetworkModel(growth, params, np.arange(4), SolverOptions(stress_rtol=1e-6, max_iterations=300))
    escapes = 0
    for s in np.linspace(1.0, 0.9, 6)[1:]:
        F = np.tile(np.diag([s, s**-0.5, s**-0.5]), (4, 1, 1))
        _, _, _, report = model.solve(F, tangent=True)
        model.commit()
        escapes += report.saddle_escapes.sum()
        for point in range(4):
            eigenvalues = np.linalg.eigvalsh(dense_hessian(growth.networks[point],
                                                           deformed_positions(model, point, F[point]), params))
            assert eigenvalues[0] >= -1e-9 * eigenvalues[-1], (s, point, eigenvalues[:3])
    assert escapes > 0
