"""Network equilibrium, stress and tangent through the batched numba kernel."""

import dataclasses

import numpy as np
import pytest

from conftest import RANK_FREE, central_difference, kirchhoff_of
from fenicsfiber.networks import FiberParameters, Network
from fenicsfiber.networks.library import generate
from fenicsfiber.networks.stress_measures import first_piola, positive_part
from fenicsfiber.networks.measures import microstructure
from network_oracles import boundary_forces, cauchy_tangent, volume_averaged_stress
from fenicsfiber.networks.model import (
    CompiledLibrary,
    NetworkConvergenceError,
    NetworkModel,
    SolverOptions,
    deformed_positions,
)
from fenicsfiber.problem.protocols import MicroscaleModel

pytestmark = RANK_FREE

B_OF = {"growth": 0.2, "delaunay": 3.0}
TIGHT = SolverOptions(rtol=1e-11, atol=1e-11, max_iterations=400)
# growth networks converged on their stress (their force creeps along near-mechanisms)
FLOPPY = SolverOptions(stress_rtol=1e-9, max_iterations=400, predictor=False)


def params(kind, **kw):
    return FiberParameters(EfAf=kw.get("EfAf", 1.0), B=B_OF[kind], volume_fraction=0.01, fiber_radius=0.05)


@pytest.fixture(scope="module", params=["growth", "delaunay"])
def library(request):
    networks, _ = generate(request.param, 3, seed=5)
    return request.param, CompiledLibrary(networks)


def ramp(model, F_final, steps=20, tangent=True, strict=True):
    """Quasi-static path I → F_final, committing each step.  ``strict=False`` lets
    growth networks that fail (a documented few per cent) drop out as NaN."""
    n = model.points
    for s in np.linspace(1.0 / steps, 1.0, steps):
        F = np.tile(np.eye(3) + s * (F_final - np.eye(3)), (n, 1, 1))
        out = model.solve(F, tangent=tangent, raise_on_failure=strict)
        model.commit()
    return F, out


def shear(gamma):
    F = np.eye(3)
    F[0, 1] = gamma
    return F


def single_fiber_network():
    nodes = np.array([[-0.5, -0.2, 0.1], [0.5, 0.3, -0.2]])
    return Network(nodes, np.array([[0, 1]]), np.ones(2, bool))


def test_single_fiber_stress_and_tangent():
    net = single_fiber_network()
    fibers = FiberParameters(EfAf=2.0, B=3.0, volume_fraction=0.01, fiber_radius=0.05)
    model = NetworkModel(CompiledLibrary([net]), fibers, [0])
    F = np.array([[1.1, 0.2, 0.0], [0.0, 0.95, 0.1], [0.0, 0.0, 1.02]])
    tau, sigma, dtau, report = model.solve(F[None], tangent=True)
    d = F @ (net.nodes[1] - net.nodes[0])
    l, L = np.linalg.norm(d), np.linalg.norm(net.nodes[1] - net.nodes[0])
    T = 2.0 / 3.0 * (np.exp(3.0 * 0.5 * ((l / L) ** 2 - 1)) - 1)
    a2 = net.total_length * fibers.fiber_area / fibers.volume_fraction
    expected = T / l * np.outer(d, d) / a2
    assert np.allclose(tau[0], expected, rtol=1e-12, atol=1e-16)
    assert np.allclose(sigma[0], expected / np.linalg.det(F), rtol=1e-12)
    assert report.iterations[0] == 0  # no interior node: nothing to solve
    h = 1e-6
    for k in range(3):
        for m in range(3):
            Fp, Fm = F.copy(), F.copy()
            Fp[k, m] += h
            Fm[k, m] -= h
            fd = (model.solve(Fp[None])[0][0] - model.solve(Fm[None])[0][0]) / (2 * h)
            assert np.allclose(dtau[0, :, :, k, m], fd, rtol=1e-6, atol=1e-9 * np.abs(dtau).max())


def test_identity_gives_zero_stress(library):
    kind, lib = library
    model = NetworkModel(lib, params(kind), np.arange(3))
    tau, _, _, report = model.solve(np.tile(np.eye(3), (3, 1, 1)))
    assert np.all(report.converged) and np.abs(tau).max() < 1e-12


def test_boundary_only_network_matches_affine_sum():
    rng = np.random.default_rng(0)
    nodes = rng.uniform(-0.5, 0.5, (30, 3))
    axis = rng.integers(0, 3, 30)
    nodes[np.arange(30), axis] = rng.choice([-0.5, 0.5], 30)
    net = Network(nodes, np.arange(30).reshape(-1, 2), np.ones(30, bool))
    fibers = FiberParameters(EfAf=1.5, B=3.0, volume_fraction=0.02, fiber_radius=0.1)
    F = np.array([[1.2, 0.1, 0.0], [0.05, 0.9, 0.0], [0.0, 0.1, 1.1]])
    tau = NetworkModel(CompiledLibrary([net]), fibers, [0]).solve(F[None])[0][0]
    x = nodes @ F.T
    a = fibers.rve_side(net.total_length)
    expected = volume_averaged_stress(x, boundary_forces(nodes, x, net.fibers, 1.5, 3.0), net.boundary, 1.0, a)
    assert np.allclose(tau, expected, rtol=1e-12)


@pytest.mark.parametrize("F_final", [shear(0.3), np.diag([1.25, 0.9, 0.95])], ids=["shear", "stretch"])
def test_equilibrium_symmetry_and_tangent(library, F_final):
    kind, lib = library
    fibers = params(kind)
    model = NetworkModel(lib, fibers, np.arange(3), TIGHT)
    F, (tau, sigma, dtau, report) = ramp(model, F_final, strict=kind == "delaunay")
    ok = report.converged
    assert ok.sum() >= 2, report.failures
    for point in np.nonzero(ok)[0]:  # interior forces vanish at the reported state
        k = model.network_of_point[point]
        net = lib.networks[k]
        x = deformed_positions(model, point, F[point])
        force = boundary_forces(net.nodes, x, net.fibers, fibers.EfAf, fibers.B)
        assert np.abs(force[~net.boundary]).max() <= 1e-10
        # and the kernel's stress is the boundary sum of those forces (independent numpy path)
        expected = volume_averaged_stress(x, force, net.boundary, 1.0, fibers.rve_side(net.total_length))
        assert np.allclose(tau[point], expected, rtol=1e-10, atol=1e-14)
    sigma, tau, dtau, F = sigma[ok], tau[ok], dtau[ok], F[ok]
    assert np.abs(sigma - np.swapaxes(sigma, 1, 2)).max() <= 1e-9 * np.abs(sigma).max()
    model = NetworkModel(lib, fibers, np.arange(3)[ok], TIGHT)  # replay the converged ones
    ramp(model, F_final, strict=False)
    dsigma = cauchy_tangent(tau, dtau, F)
    fd = central_difference(kirchhoff_of(model, output=1), model, F, 1e-5)
    good = np.all(np.isfinite(fd), axis=(1, 2, 3, 4))
    assert good.sum() >= 2
    assert np.abs(fd[good] - dsigma[good]).max() <= 1e-5 * np.abs(dsigma[good]).max()


def test_objectivity(library):
    kind, lib = library
    rng = np.random.default_rng(7)
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    R = q * np.sign(np.diag(r))
    R = R if np.linalg.det(R) > 0 else -R
    F_final = np.array([[1.15, 0.1, 0.0], [0.0, 0.95, 0.05], [0.0, 0.0, 1.0]])
    strict = kind == "delaunay"
    one = NetworkModel(lib, params(kind), np.arange(3), TIGHT)
    _, (_, sigma, _, _) = ramp(one, F_final, tangent=False, strict=strict)
    two = NetworkModel(lib, params(kind), np.arange(3), TIGHT)
    for s in np.linspace(1.0 / 20, 1.0, 20):  # the same path, rotated at every step
        F = np.tile(R @ (np.eye(3) + s * (F_final - np.eye(3))), (3, 1, 1))
        _, rotated, _, _ = two.solve(F, raise_on_failure=strict)
        two.commit()
    both = np.all(np.isfinite(sigma), axis=(1, 2)) & np.all(np.isfinite(rotated), axis=(1, 2))
    assert both.sum() >= 2
    scale = np.abs(sigma[both]).max()
    # growth networks are floppy: equilibria are not unique, so allow a path tolerance
    tolerance = 1e-8 if kind == "delaunay" else 2e-2
    assert np.abs(rotated[both] - R @ sigma[both] @ R.T).max() <= tolerance * scale


def test_results_independent_of_batch_size_and_threads(library):
    import numba

    kind, lib = library
    F_final = shear(0.2)
    big = NetworkModel(lib, params(kind), np.array([0, 1, 2, 0, 1, 2]))
    _, (tau_big, _, dtau_big, _) = ramp(big, F_final, strict=False)
    small = NetworkModel(lib, params(kind), np.array([1]))
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        _, (tau_small, _, dtau_small, _) = ramp(small, F_final, strict=False)
    finally:
        numba.set_num_threads(threads)
    for i in (1, 4):
        assert np.array_equal(tau_big[i], tau_small[0], equal_nan=True)
        assert np.array_equal(dtau_big[i], dtau_small[0], equal_nan=True)


def test_commit_and_rollback(library):
    kind, lib = library
    model = NetworkModel(lib, params(kind), [0])
    ramp(model, shear(0.1), steps=10, tangent=False)
    saved = model.x.copy()
    model.solve(shear(0.11)[None])
    assert not np.array_equal(model.x, saved)
    model.rollback()
    assert np.array_equal(model.x, saved)


def test_rebase_moves_the_start_until_commit_or_rollback(library):
    """SolverOptions.start = "first_iterate": after ``rebase`` an evaluation starts from the
    last one's state (the same equilibrium, reached in fewer steps, and the same answer at
    every repeat); ``rollback`` starts from the committed state again (the first answer,
    bit for bit), and after ``commit`` the start is the new committed state (what a fresh
    model given the committed fields starts from)."""
    kind, lib = library
    options = FLOPPY if kind == "growth" else TIGHT
    assert NetworkModel(lib, params(kind), [0], options).rebases_left == 0  # start = "committed"
    options = dataclasses.replace(options, start="first_iterate")
    model = NetworkModel(lib, params(kind), [0, 1, 2], options)
    assert isinstance(model, MicroscaleModel)
    ramp(model, shear(0.1), steps=5, tangent=False)
    F1, F2, F3 = (np.tile(shear(g), (3, 1, 1)) for g in (0.14, 0.141, 0.16))
    committed_F2 = model.solve(F2)
    model.solve(F1)
    assert model.rebases_left == 1
    model.rebase()
    assert model.rebases_left == 0
    rebased_F2 = model.solve(F2)
    assert rebased_F2[3].iterations.sum() < committed_F2[3].iterations.sum()
    change = np.abs(rebased_F2[0] - committed_F2[0]).max() / np.abs(committed_F2[0]).max()
    assert change <= 1e-8  # measured: growth 1.4e-9 (stress_rtol 1e-9), Delaunay 8.7e-14
    model.solve(F3)
    assert np.array_equal(model.solve(F2)[0], rebased_F2[0])  # still from F1's state
    model.rollback()
    assert np.array_equal(model.solve(F2)[0], committed_F2[0])
    assert model.rebases_left == 1
    model.solve(F1)
    model.rebase()
    model.solve(F2)
    model.commit()
    assert model.rebases_left == 1
    fresh = NetworkModel(lib, params(kind), [0, 1, 2], options)
    fresh.restore_fields(model.committed_fields())
    assert np.array_equal(model.solve(F3)[0], fresh.solve(F3)[0])


def test_secant_start_saves_iterations_and_keeps_the_stress(library):
    """SolverOptions.secant: a step's solves start along each network's own last step.
    On a steady shear-and-compression ramp that takes fewer network iterations than the
    affine start from the third step on, the stress stays where the affine start puts it
    (within the solver's reach on floppy networks), an evaluation is a function of F and
    the committed states (repeated, and after moving the committed fields to a fresh
    model, bit for bit)."""
    kind, lib = library
    points = [0, 1, 2, 0, 1, 2]
    options = dict(rtol=1e-10, stress_rtol=1e-9 if kind == "growth" else 0.0, max_iterations=400, predictor=False)
    steps = {}
    for secant in (False, True):
        model = NetworkModel(lib, params(kind), points, SolverOptions(secant=secant, **options))
        steps[secant] = []
        for step in range(1, 7):
            F = np.tile(np.eye(3), (len(points), 1, 1))
            F[:, 0, 1], F[:, 2, 2] = 0.04 * step, 1.0 - 0.01 * step
            tau, _, _, report = model.solve(F)
            assert np.array_equal(model.solve(F)[0], tau)
            steps[secant].append(int(report.iterations.sum()))
            model.commit()
        steps[secant].append(tau)
        fresh = NetworkModel(lib, params(kind), points, model.options)
        fresh.restore_fields(model.committed_fields())
        F[:, 0, 1] += 0.04
        assert np.array_equal(model.solve(F)[0], fresh.solve(F)[0])
    saved = sum(steps[False][2:6]) - sum(steps[True][2:6])  # measured: growth 414 of 1464, Delaunay 8 of 88
    assert saved > 0 if kind == "growth" else saved >= 0
    assert np.abs(steps[True][6] - steps[False][6]).max() <= 1e-4 * np.abs(steps[False][6]).max()
    with pytest.raises(ValueError, match="secant needs predictor = false"):
        SolverOptions(secant=True)


def test_predictor_that_raises_the_energy_is_not_used():
    """The dx/dF predictor is a start only where it lowers the energy below the affine
    start's: with the committed sensitivity spoiled inside the predictor's trust bound
    (every interior node moved by 0.8 of it, in random directions), an evaluation is bit for
    bit that of the affine start (the points as if they had no sensitivity); the true
    sensitivity is used, and saves network iterations."""
    lib = CompiledLibrary(generate("delaunay", 3, seed=5)[0])
    points = [0, 1, 2]
    model = NetworkModel(lib, params("delaunay"), points, TIGHT)  # predictor on (the default)
    ramp(model, shear(0.1), steps=5)
    fields = model.committed_fields()
    F = np.tile(shear(0.12), (len(points), 1, 1))  # ΔF: 0.02 in F_01 (sensitivity column 1)

    def answer(**changed):
        fresh = NetworkModel(lib, params("delaunay"), points, TIGHT)
        fresh.restore_fields({**fields, **{name: (fields[name][0], flat) for name, flat in changed.items()}})
        tau, _, _, report = fresh.solve(F)
        return tau, report.iterations

    predicted = answer()
    affine = answer(has_sens=np.zeros(len(points), np.bool_))
    assert predicted[1].sum() < affine[1].sum()
    sens = fields["sens"][1].reshape(-1, 9).copy()
    sens[:, 1] = 4.0 * np.random.default_rng(0).choice([-1.0, 1.0], len(sens))  # moves of 0.08 ≤ 5 × 0.02
    spoiled = answer(sens=sens.reshape(-1))
    assert np.array_equal(spoiled[0], affine[0]) and np.array_equal(spoiled[1], affine[1])


def test_committed_state_moves_to_a_fresh_model(library):
    """What a checkpoint saves is all the state there is: a fresh model given the
    committed fields answers the next F exactly as the original does."""
    kind, lib = library
    original = NetworkModel(lib, params(kind), [0, 1, 2, 1])
    ramp(original, shear(0.2), steps=4, tangent=False, strict=False)
    fresh = NetworkModel(lib, params(kind), [0, 1, 2, 1])
    fresh.restore_fields(original.committed_fields())
    F = np.tile(shear(0.25), (4, 1, 1))
    (tau_a, _, dtau_a, _), (tau_b, _, dtau_b, _) = (m.solve(F, tangent=True, raise_on_failure=False)
                                                    for m in (original, fresh))
    assert np.array_equal(tau_a, tau_b, equal_nan=True) and np.array_equal(dtau_a, dtau_b, equal_nan=True)
    with pytest.raises(ValueError, match="does not fit these networks"):  # (the fingerprint guards the placement)
        NetworkModel(lib, params(kind), [0, 1, 2]).restore_fields(original.committed_fields())


def test_linearised_points_are_second_order_accurate():
    """A point linearised from its committed solve (SolverOptions.skip_tol) errs by O(|ΔF|²)
    against solving it: halving ΔF quarters the error; an unlinearisable point is refused.
    (Delaunay networks: unique equilibria, so the exact stress is a smooth function of F.)"""
    networks, _ = generate("delaunay", 3, seed=5)
    options = SolverOptions(rtol=1e-11, atol=1e-11, max_iterations=400, skip_tol=0.05)
    model = NetworkModel(CompiledLibrary(networks), params("delaunay"), [0, 1, 2], options)
    assert not model.barely_moved(np.tile(shear(0.01), (3, 1, 1))).any()  # nothing solved with a tangent yet
    F0, _ = ramp(model, shear(0.15), steps=5)
    errors = []
    for eps in (0.02, 0.01, 0.005):
        F = F0 + eps * np.array([[0.3, 1.0, 0.0], [0.2, -0.4, 0.1], [0.0, 0.5, 0.2]])
        mask = model.barely_moved(F)
        assert mask.all()
        lin, _, dlin, report = model.solve(F, tangent=True, linearise=mask)
        exact, _, _, _ = model.solve(F, tangent=True)
        assert report.linearised.all() and not report.iterations.any()
        errors.append(np.abs(lin - exact).max() / np.abs(exact).max())
    assert errors[0] < 5e-2 and 3.0 < errors[0] / errors[1] < 5.0 and 3.0 < errors[1] / errors[2] < 5.0
    far = F0 + 0.1 * np.eye(3)
    assert not model.barely_moved(far).any()
    model.rollback()
    with pytest.raises(ValueError, match="only points with a committed solve"):
        NetworkModel(CompiledLibrary(networks), params("delaunay"), [0], options).solve(
            shear(0.01)[None], tangent=True, linearise=np.ones(1, bool))


def test_networks_with_short_fibers_converge_at_tiny_strain():
    """Delaunay networks clipped at the cube faces have very short fibers (down to 2e-4 of
    the RVE); at the strains far from a focal adhesion on the first load step (1e-7 and
    below) their residual's round-off exceeded the strain-scaled tolerance and they failed
    by the hundred. With the round-off floor they converge, to the linear-regime stress."""
    networks, _ = generate("delaunay", 8, seed=3, boundary="clip")
    assert min(n.lengths.min() for n in networks) < 1e-3  # the short fibers of the case
    slopes = {}
    for strain in (1e-5, 1e-7, 1e-9):
        model = NetworkModel(CompiledLibrary(networks), params("delaunay"), np.arange(8))
        tau, _, _, report = model.solve(np.tile(shear(strain), (8, 1, 1)), tangent=True, raise_on_failure=False)
        assert report.converged.all(), f"strain {strain}: {report.failures}"
        slopes[strain] = tau[:, 0, 1] / strain
    for strain in (1e-7, 1e-9):  # linear regime: the same shear modulus per network
        assert np.allclose(slopes[strain], slopes[1e-5], rtol=1e-3)


def test_failed_network_is_reported_never_used(library):
    kind, lib = library
    model = NetworkModel(lib, params(kind), np.arange(3), SolverOptions(max_iterations=1, predictor=False))
    F = np.tile(shear(0.3), (3, 1, 1))
    with pytest.raises(NetworkConvergenceError, match="did not converge"):
        model.solve(F)
    tau, _, _, report = model.solve(F, raise_on_failure=False)
    assert len(report.failures) > 0
    assert np.all(np.isnan(tau[~report.converged]))


def test_uniaxial_stretch_aligns_fibers():
    networks, _ = generate("delaunay", 2, seed=3)
    model = NetworkModel(CompiledLibrary(networks), params("delaunay"), [0, 1], TIGHT)
    F, _ = ramp(model, np.diag([1 / 1.6**0.5, 1.6, 1 / 1.6**0.5]), tangent=False)
    for point, net in enumerate(networks):
        x = deformed_positions(model, point, F[point])
        m = microstructure(net.nodes, x, net.fibers, 1.0, 3.0)
        assert m["delta_alpha"] > 0.05 and abs(m["direction"][1]) > 0.9, m
        assert m["tension_fraction"] + m["compression_fraction"] == pytest.approx(1.0, abs=0.01)
        assert m["force_max"] > 0 > m["force_min"]


@pytest.mark.parametrize("F, message", [
    (np.full((1, 3, 3), np.nan), "finite"),
    (np.diag([1.0, 1.0, -1.0])[None], "det F"),
    (np.eye(3), "shape"),
    (np.tile(np.eye(3), (2, 1, 1)), "shape"),
])
def test_bad_deformation_rejected(F, message):
    model = NetworkModel(CompiledLibrary([single_fiber_network()]), params("delaunay"), [0])
    with pytest.raises(ValueError, match=message):
        model.solve(F)


def test_bad_model_input():
    lib = CompiledLibrary([single_fiber_network()])
    with pytest.raises(ValueError, match="network_of_point"):
        NetworkModel(lib, params("delaunay"), [1])
    with pytest.raises(ValueError, match="tolerances"):
        SolverOptions(rtol=0.0)
    with pytest.raises(ValueError, match=r"start must be one of \['committed', 'first_iterate', 'second_iterate'\]"):
        SolverOptions(start="last_iterate")


def test_piola_tangent_of_network_stress(library):
    """dP/dF from first_piola(τ, dτ/dF, F) against central differences of P = τ F⁻ᵀ,
    with τ and dτ/dF from the networks (each evaluation from the committed state)."""
    kind, lib = library
    model = NetworkModel(lib, params(kind), [0, 1], TIGHT)
    F, _ = ramp(model, shear(0.15), steps=5, tangent=False)
    F = F + 0.01 * np.random.default_rng(2).standard_normal((2, 3, 3))
    tau, _, dtau, _ = model.solve(F, tangent=True)
    P, dP = first_piola(tau, dtau, F)
    h = 1e-6
    for k in range(3):
        for m in range(3):
            pair = []
            for sign in (1.0, -1.0):
                Fh = F.copy()
                Fh[:, k, m] += sign * h
                pair.append(first_piola(model.solve(Fh)[0], dtau, Fh)[0])
            fd = (pair[0] - pair[1]) / (2 * h)
            assert np.allclose(dP[..., k, m], fd, rtol=1e-4, atol=1e-6 * np.abs(dP).max())


def test_positive_part_is_the_nearest_positive_semidefinite_tangent():
    """positive_part(dP) is positive semidefinite, leaves a positive semidefinite (major-
    symmetric) tangent as it is, and is nearer to an indefinite one, in the Frobenius norm
    of the 9 × 9 operator, than any other positive semidefinite one (Higham 1988) — checked
    against positive semidefinite ones near it."""
    rng = np.random.default_rng(5)
    G = rng.standard_normal((3, 9, 9))
    psd = np.einsum("nij,nkj->nik", G, G)
    assert np.allclose(positive_part(psd.reshape(3, 3, 3, 3, 3)).reshape(3, 9, 9), psd, atol=1e-12)
    indefinite = psd - 30.0 * np.eye(9)
    projected = positive_part(indefinite.reshape(3, 3, 3, 3, 3)).reshape(3, 9, 9)
    assert np.linalg.eigvalsh(projected).min() >= -1e-12 * np.abs(indefinite).max()
    assert np.linalg.eigvalsh(indefinite).min(axis=1).max() < 0
    distance = np.linalg.norm(projected - indefinite, axis=(1, 2))
    for _ in range(200):
        H = rng.standard_normal((3, 9, 9))
        H = 0.5 * (H + np.swapaxes(H, 1, 2))
        values, vectors = np.linalg.eigh(projected + 0.1 * H)  # a nearby one, made semidefinite
        other = np.einsum("nij,nj,nkj->nik", vectors, np.maximum(values, 0.0), vectors)
        assert np.all(distance <= np.linalg.norm(other - indefinite, axis=(1, 2)) + 1e-12)
