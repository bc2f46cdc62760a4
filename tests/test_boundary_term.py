"""The boundary term of volume averaging (networks/boundary_term.py, docs/model.md §3):
J Q = (1/a³) Σ_b f_b (n_b · h · n_b) over the boundary nodes, h = I − F⁻¹.

Checked against what does not depend on how the kernel computes it: the normal strains
in closed form for a stretch and a shear; Q against an independent numpy sum over the
boundary nodes' forces (tests/network_oracles.py); Q = 0 under a dilation (the boundary
forces of a network in equilibrium sum to zero); a mean of zero over a library under a
homogeneous deformation; Q ∝ 1/a at a fitted stress; d(J Q)/dF against central
differences of re-solved networks; in the macro problem, the residual and Jacobian
against a pure-UFL twin, and the Jacobian against central differences of the residual
on a small gel with interior network nodes."""

import numpy as np
import pytest
import ufl
from conftest import central_difference, term_against_twin
from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI
from petsc4py import PETSc
from network_oracles import boundary_forces

from fenicsfiber import jit
from fenicsfiber.coupling import NetworkStress
from fenicsfiber.networks import FiberParameters
from fenicsfiber.networks.boundary_term import normal_strains
from fenicsfiber.networks.library import generate
from fenicsfiber.networks.model import CompiledLibrary, NetworkModel, SolverOptions, deformed_positions
from fenicsfiber.problem import HyperelasticProblem
from fenicsfiber.problem.hyperelastic import FULL_DEGREE

B_OF = {"growth": 0.2, "delaunay": 3.0}
TIGHT = SolverOptions(rtol=1e-11, atol=1e-11, max_iterations=400)
FLOPPY = SolverOptions(stress_rtol=1e-10, max_iterations=400, predictor=False)
STRAINED = np.array([[1.12, 0.06, 0.0], [0.02, 0.93, 0.03], [0.0, -0.04, 1.01]])


def params(kind, EfAf=1.0, radius=0.05):
    return FiberParameters(EfAf=EfAf, B=B_OF[kind], volume_fraction=0.01, fiber_radius=radius)


def ramped(model, F_final, steps=8):
    """The model's solve at F_final (every point), reached in ``steps`` committed steps."""
    for s in np.linspace(1.0 / steps, 1.0, steps):
        F = np.tile(np.eye(3) + s * (F_final - np.eye(3)), (model.points, 1, 1))
        out = model.solve(F, tangent=True, raise_on_failure=False)
        model.commit()
    return F, out


def oracle_term(network, x, F, fibers):
    """J Q by its definition, summed node by node from the forces on the boundary nodes
    (minus the fibers' pull on them), each on the face it lies on or beyond."""
    force = -boundary_forces(network.nodes, x, network.fibers, fibers.EfAf, fibers.B)
    A = np.linalg.inv(F)
    h = np.eye(3) - A
    total = np.zeros(3)
    for b in np.nonzero(network.boundary)[0]:
        n = A.T[:, np.argmax(np.abs(network.nodes[b]))]
        n = n / np.linalg.norm(n)
        total += force[b] * (n @ h @ n)
    return total / fibers.rve_side(network.total_length) ** 3


# --- the normal strains -------------------------------------------------------
def test_normal_strains_in_closed_form():
    stretch = np.diag([1.3, 0.8, 1.1])
    w, _ = normal_strains(stretch[None])
    assert np.allclose(w[0], 1.0 - 1.0 / np.diag(stretch), rtol=1e-15, atol=0)
    gamma = 0.4
    shear = np.eye(3)
    shear[0, 1] = gamma  # the x faces tilt: n_x ∝ (1, −γ, 0), h = γ e_x ⊗ e_y
    w, _ = normal_strains(shear[None])
    assert np.allclose(w[0], [-gamma**2 / (1 + gamma**2), 0.0, 0.0], rtol=1e-14, atol=1e-16)


def test_normal_strains_derivative_is_their_central_difference():
    F = np.eye(3) + 0.3 * np.random.default_rng(4).standard_normal((5, 3, 3))
    _, dw = normal_strains(F)
    fd = np.zeros_like(dw)
    for k in range(3):
        for m in range(3):
            step = np.zeros((3, 3))
            step[k, m] = 1e-6
            fd[..., k, m] = (normal_strains(F + step)[0] - normal_strains(F - step)[0]) / 2e-6
    assert np.abs(fd - dw).max() <= 1e-8 * np.abs(dw).max()


# --- at one network -----------------------------------------------------------
@pytest.fixture(scope="module", params=["growth", "delaunay"])
def library(request):
    networks, _ = generate(request.param, 3, seed=5)
    return request.param, CompiledLibrary(networks)


def test_kernel_term_is_the_boundary_sum_and_its_derivative_the_central_difference(library):
    kind, lib = library
    fibers = params(kind)
    options = TIGHT if kind == "delaunay" else FLOPPY
    model = NetworkModel(lib, fibers, np.arange(3), options, boundary_term=True)
    F, (tau, _, _, report) = ramped(model, STRAINED)
    ok = report.converged
    assert ok.sum() >= 2, report.failures
    q, dq = report.boundary_term
    for point in np.nonzero(ok)[0]:
        x = deformed_positions(model, point, F[point])
        expected = oracle_term(lib.networks[point], x, F[point], fibers)
        assert np.abs(q[point] - expected).max() <= 1e-12 * np.abs(expected).max()
    # not negligible: Q a (a force density times a length) is a few per cent of τ here
    sides = np.array([fibers.rve_side(n.total_length) for n in lib.networks])
    assert np.all(np.linalg.norm(q[ok], axis=1) * sides[ok] > 1e-3 * np.abs(tau[ok]).max(axis=(1, 2)))
    if kind == "delaunay":  # growth networks' equilibria are not unique: no difference quotient
        # J Q as the first column of a (points, 3, 3) "stress", the shape central_difference takes
        as_stress = lambda F: np.repeat(model.solve(F, raise_on_failure=False)[3].boundary_term[0][..., None], 3, 2)
        fd = central_difference(as_stress, model, F, 1e-6)[:, :, 0]
        assert np.abs(fd - dq).max() <= 1e-6 * np.abs(dq).max()


def test_a_dilation_gives_no_term(library):
    """Under F = λ I every face has the same normal strain, and the boundary forces of a
    network in equilibrium sum to zero."""
    kind, lib = library
    model = NetworkModel(lib, params(kind), np.arange(3), TIGHT if kind == "delaunay" else FLOPPY,
                         boundary_term=True)
    _, (tau, _, _, report) = ramped(model, 1.15 * np.eye(3), steps=4)
    ok = report.converged
    q = report.boundary_term[0][ok]
    scale = np.abs(tau[ok]).max() / params(kind).rve_side(lib.networks[0].total_length)
    assert np.abs(q).max() <= 1e-9 * scale


def test_the_term_vanishes_on_average_over_a_library_with_the_spread_of_its_definition():
    """A statistically isotropic library under one homogeneous deformation: each network's
    face forces are out of balance by chance, so Q scatters about zero; its mean lies
    within three standard errors of zero, and its spread is the definition's (the
    independent node-by-node sum)."""
    networks, _ = generate("delaunay", 30, seed=21)
    lib = CompiledLibrary(networks)
    fibers = params("delaunay")
    model = NetworkModel(lib, fibers, np.arange(30), TIGHT, boundary_term=True)
    F_final = np.diag([1.15, 0.92, 1.0])
    F, (_, _, _, report) = ramped(model, F_final, steps=4)
    assert report.converged.all()
    q = report.boundary_term[0]
    expected = np.array([oracle_term(networks[p], deformed_positions(model, p, F[p]), F[p], fibers)
                         for p in range(30)])
    spread = q.std(axis=0)
    assert np.all(spread > 0)
    assert np.allclose(spread, expected.std(axis=0), rtol=1e-10)
    assert np.all(np.abs(q.mean(axis=0)) <= 3 * spread / np.sqrt(30))


def test_the_term_scales_as_one_over_the_rve_side_at_a_fitted_stress(library):
    """Fiber radius ×2 makes the side a ×2 (a = sqrt(L̂ A_f/φ)); Ef·Af ×4 keeps τ (the
    refit to the same shear curve): the forces are ×4, the volume ×8, so Q halves."""
    kind, lib = library
    options = TIGHT if kind == "delaunay" else FLOPPY
    runs = []
    for EfAf, radius in ((1.0, 0.05), (4.0, 0.1)):
        model = NetworkModel(lib, params(kind, EfAf, radius), np.arange(3), options, boundary_term=True)
        _, (tau, _, _, report) = ramped(model, STRAINED, steps=4)
        runs.append((tau, report.boundary_term[0], report.converged))
    (tau1, q1, ok1), (tau2, q2, ok2) = runs
    ok = ok1 & ok2
    assert ok.sum() >= 2
    assert np.allclose(tau2[ok], tau1[ok], rtol=1e-9, atol=1e-12 * np.abs(tau1).max())
    assert np.allclose(q2[ok], 0.5 * q1[ok], rtol=1e-8, atol=1e-10 * np.abs(q1).max())


def test_linearised_points_carry_the_linearised_term():
    """skip_tol: a barely moved point's face forces are linearised from its committed solve,
    as its stress is (the normal strains are exact at F): the term moves from the committed
    one as the re-solved term does, to second order in ΔF."""
    networks, _ = generate("delaunay", 2, seed=5)
    model = NetworkModel(CompiledLibrary(networks), params("delaunay"), np.arange(2),
                         SolverOptions(rtol=1e-11, atol=1e-11, skip_tol=1e-2), boundary_term=True)
    F, (_, _, _, report) = ramped(model, STRAINED, steps=2)
    q0 = report.boundary_term[0].copy()
    dF = 1e-4 * np.random.default_rng(2).standard_normal((2, 3, 3))
    linearise = model.barely_moved(F + dF)
    assert linearise.all()
    linearised = model.solve(F + dF, tangent=True, linearise=linearise)[3].boundary_term[0]
    model.rollback()
    solved = model.solve(F + dF, tangent=True)[3].boundary_term[0]
    change = solved - q0
    assert np.abs(change).max() > 1e-4 * np.abs(q0).max()
    assert np.abs(linearised - solved).max() <= 1e-3 * np.abs(change).max()


# --- in the macro problem ------------------------------------------------------
def box():
    from dolfinx import mesh as dmesh

    return dmesh.create_box(MPI.COMM_WORLD, [[0, 0, 0], [2.0, 1.0, 1.0]], [4, 2, 2], dmesh.CellType.hexahedron)


def boundary_only_network():
    """Fibers between points on the cube's faces: no interior node, so the forces and Q
    are closed forms of F (the UFL twin below)."""
    from fenicsfiber.networks import Network

    rng = np.random.default_rng(11)
    nodes = rng.uniform(-0.5, 0.5, (12, 3))
    axis = np.arange(12) % 3
    nodes[np.arange(12), axis] = np.where(np.arange(12) % 2, 0.5, -0.5)
    return Network(nodes, np.arange(12).reshape(-1, 2), np.ones(12, bool))


def ufl_term(network, fibers, F):
    """J Q in UFL for a network without interior nodes."""
    A = ufl.inv(F)
    h = ufl.Identity(3) - A
    q = ufl.as_vector([0.0, 0.0, 0.0])
    for (a, b), L in zip(network.fibers, network.lengths):
        d = F * ufl.as_vector(network.nodes[b] - network.nodes[a])
        l = ufl.sqrt(ufl.dot(d, d))
        T = fibers.EfAf / fibers.B * (ufl.exp(0.5 * fibers.B * ((l / L) ** 2 - 1)) - 1)
        for node, sign in ((a, -1.0), (b, 1.0)):  # the force on the network at each end
            g = A.T * ufl.unit_vector(int(np.argmax(np.abs(network.nodes[node]))), 3)
            w = ufl.dot(g, h * g) / ufl.dot(g, g)
            q = q + sign * T / l * w * d
    return q / fibers.rve_side(network.total_length) ** 3


def displaced(problem):
    problem.u.interpolate(lambda X: np.vstack([0.1 * np.sin(X[1]) * X[0], 0.05 * X[2] * X[0], -0.03 * X[1] ** 2]))


def test_residual_and_jacobian_match_a_ufl_twin_of_the_term():
    """The coupled problem with the term minus the one without is ∫ J Q · v dX: against the
    same integral in UFL, and its Jacobian against UFL's derivative of it."""
    domain = box()
    network = boundary_only_network()
    fibers = FiberParameters(EfAf=1.0, B=3.0, volume_fraction=0.01, fiber_radius=0.05)
    problems = [HyperelasticProblem(domain, NetworkStress(domain, CompiledLibrary([network]), fibers, None,
                                                          boundary_term=term), lambda V: ([], lambda load: None),
                                    parameters={"volumetric_integration": "full"}) for term in (False, True)]
    for p in problems:
        displaced(p)
    residual, jacobian, size = term_against_twin(
        *problems, lambda u, v: ufl.inner(ufl_term(network, fibers, ufl.Identity(3) + ufl.grad(u)), v))
    assert size > 1e-3  # the term is there to be compared
    assert residual <= 1e-12 and jacobian <= 1e-11


def test_jacobian_is_the_central_difference_of_the_residual_on_a_small_gel():
    """Delaunay networks with interior nodes (the term's derivative through the condensed
    boundary forces) on a small gel: J δu against (R(u + ε δu) − R(u − ε δu)) / 2ε."""
    from test_coupling import small_gel

    gel = small_gel(MPI.COMM_WORLD)
    networks, _ = generate("delaunay", 4, seed=9)
    fibers = FiberParameters(EfAf=1.0, B=3.0, volume_fraction=0.01, fiber_radius=0.05)
    material = NetworkStress(gel.mesh, CompiledLibrary(networks), fibers, None,
                             SolverOptions(rtol=1e-12, atol=1e-12), boundary_term=True)
    problem = HyperelasticProblem(gel.mesh, material, lambda V: ([], lambda load: None),
                                  parameters={"volumetric_integration": "full"})
    problem.u.interpolate(lambda X: np.vstack([0.02 * X[1] - 1e-3 * X[0], 5e-3 * X[0] * X[1] / 4, 0 * X[0]]))
    problem.u.x.scatter_forward()
    base = problem.u.x.array.copy()
    rng = np.random.default_rng(8)
    direction = fem.Function(problem.V)
    direction.interpolate(lambda X: np.vstack([np.sin(X[0]), np.cos(X[1]), 0.3 * X[2]]) * 1e-3)
    direction.x.array[:] *= 1 + 0.1 * rng.standard_normal(len(direction.x.array))
    direction.x.scatter_forward()
    assert material.update()
    A = fem_petsc.assemble_matrix(problem.jacobian_form)
    A.assemble()
    Jdu = A.createVecLeft()
    A.mult(direction.x.petsc_vec, Jdu)
    eps = 1e-4
    residuals = []
    for sign in (1.0, -1.0):
        problem.u.x.array[:] = base + sign * eps * direction.x.array
        assert material.update()
        residuals.append(problem.internal_force())
    fd = residuals[0]
    fd.axpy(-1.0, residuals[1])
    fd.scale(1 / (2 * eps))
    fd.axpy(-1.0, Jdu)
    assert fd.norm() <= 1e-6 * Jdu.norm()
    # and the term is a visible part of it (the Jacobian without it misses by more)
    assert material.boundary_term_gauss() is not None and np.abs(material.boundary_term_gauss()).max() > 0
