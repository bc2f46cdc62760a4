"""Networks at quadrature points against a pure-UFL twin of the same constitutive law."""

import dataclasses

import numpy as np
import pytest
import ufl
from dolfinx import fem, mesh as dmesh
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI

from fenicsfiber.coupling import NetworkStress, gauss_points, network_assignment
from fenicsfiber.errors import ConvergenceError, SceneError
from fenicsfiber.materials import NeoHookean
from fenicsfiber.mesh import GelGeometry, build_gel_mesh
from fenicsfiber.networks import FiberParameters, Network
from fenicsfiber.networks.library import generate
from fenicsfiber.networks.model import CompiledLibrary, SolverOptions
from fenicsfiber.problem import HyperelasticProblem, solve_load_path
from fenicsfiber.problem.loads import gel_traction
from fenicsfiber.problem.protocols import MaterialLifecycle

FIBERS = FiberParameters(EfAf=1.0, B=3.0, volume_fraction=0.01, fiber_radius=0.05)
MATRIX = NeoHookean(G=0.010, nu=0.49)


def boundary_only_network():
    """Six fibers joining points on the cube faces: the stress has a closed form."""
    rng = np.random.default_rng(11)
    nodes = rng.uniform(-0.5, 0.5, (12, 3))
    axis = np.arange(12) % 3
    nodes[np.arange(12), axis] = np.where(np.arange(12) % 2, 0.5, -0.5)
    return Network(nodes, np.arange(12).reshape(-1, 2), np.ones(12, bool))


class UFLTwin:
    """P = τ F⁻ᵀ with τ = (1/a²) Σ_f (T_f / l_f) (F D_f) ⊗ (F D_f), plus the neo-Hookean matrix."""

    def __init__(self, network, fibers, matrix):
        self.network, self.fibers, self.matrix = network, fibers, matrix

    def first_piola(self, F):
        net, p = self.network, self.fibers
        inv_a2 = 1.0 / p.rve_side(net.total_length) ** 2
        tau = 0 * ufl.Identity(3)
        for (a, b), L in zip(net.fibers, net.lengths):
            d = F * ufl.as_vector(net.nodes[b] - net.nodes[a])
            l = ufl.sqrt(ufl.dot(d, d))
            T = p.EfAf / p.B * (ufl.exp(0.5 * p.B * ((l / L) ** 2 - 1)) - 1)
            tau = tau + inv_a2 * T / l * ufl.outer(d, d)
        J = ufl.det(F)
        G, nu = self.matrix.G, self.matrix.nu
        lam = 2 * G * nu / (1 - 2 * nu)
        tau = tau + G * (F * F.T - ufl.Identity(3)) + lam * ufl.ln(J) * ufl.Identity(3)
        return tau * ufl.inv(F).T


def box():
    return dmesh.create_box(MPI.COMM_WORLD, [[0, 0, 0], [2.0, 1.0, 1.0]], [4, 2, 2], dmesh.CellType.hexahedron)


def clamped_left_pulled_right(domain):
    def dirichlet(V):
        g = fem.Function(V)
        left = fem.locate_dofs_geometrical(V, lambda X: np.isclose(X[0], 0.0))
        right = fem.locate_dofs_geometrical(V, lambda X: np.isclose(X[0], 2.0))

        def update(load):
            g.interpolate(lambda X: np.vstack([0.3 * load * X[0] / 2.0, 0.1 * load * X[1] * X[0] / 2.0, 0 * X[0]]))

        return [fem.dirichletbc(g, left), fem.dirichletbc(g, right)], update

    return dirichlet


FULL = {"volumetric_integration": "full"}  # the twin's matrix term is at all 8 points


def pair(domain, dirichlet=None):
    net = boundary_only_network()
    dirichlet = dirichlet or (lambda V: ([], lambda load: None))
    coupled = HyperelasticProblem(domain, NetworkStress(domain, CompiledLibrary([net]), FIBERS, MATRIX), dirichlet,
                                  parameters=FULL)
    twin = HyperelasticProblem(domain, UFLTwin(net, FIBERS, MATRIX), dirichlet, parameters=FULL)
    return coupled, twin


def test_matrix_term_follows_the_volumetric_rule():
    """Networks + matrix with reduced minus with full integration equals the neo-Hookean
    matrix alone with reduced minus with full: the rule acts on the matrix's λ ln J term."""
    domain = box()
    library = CompiledLibrary([boundary_only_network()])
    forces = {}
    for rule in ("reduced", "full"):
        for name, material in (("coupled", NetworkStress(domain, library, FIBERS, MATRIX)), ("matrix", MATRIX)):
            p = HyperelasticProblem(domain, material, lambda V: ([], lambda load: None),
                                    parameters={"volumetric_integration": rule})
            p.u.interpolate(lambda X: np.vstack([0.1 * X[0] * X[1], -0.08 * X[1] * X[2], 0.05 * X[0] ** 2]))
            forces[name, rule] = p.internal_force()
    coupled = forces["coupled", "reduced"] - forces["coupled", "full"]
    matrix = forces["matrix", "reduced"] - forces["matrix", "full"]
    assert matrix.norm() > 1e-3 * forces["matrix", "full"].norm()  # the rules do differ here
    assert (coupled - matrix).norm() <= 1e-12 * forces["coupled", "full"].norm()


def test_stress_without_energy_split_refuses_reduced_integration():
    with pytest.raises(SceneError, match="volumetric_integration must be 'full'"):
        HyperelasticProblem(box(), UFLTwin(boundary_only_network(), FIBERS, MATRIX), lambda V: ([], lambda load: None))


def test_residual_and_jacobian_match_ufl_twin():
    coupled, twin = pair(box())
    for p in (coupled, twin):
        p.u.interpolate(lambda X: np.vstack([0.1 * np.sin(X[1]) * X[0], 0.05 * X[2] * X[0], -0.03 * X[1] ** 2]))
    r1, r2 = coupled.internal_force(), twin.internal_force()
    r1.axpy(-1.0, r2)
    assert r1.norm() <= 1e-12 * r2.norm()
    mats = []
    for p in (coupled, twin):
        A = fem_petsc.assemble_matrix(p.jacobian_form)
        A.assemble()
        mats.append(A)
    mats[0].axpy(-1.0, mats[1])
    assert mats[0].norm() <= 1e-11 * mats[1].norm()


def test_solution_matches_ufl_twin_with_quadratic_convergence():
    domain = box()
    coupled, twin = pair(domain, clamped_left_pulled_right(domain))
    residuals = []
    coupled._snes.setMonitor(lambda snes, it, norm: residuals.append(norm))
    for p in (coupled, twin):
        solve_load_path(p, steps=2)
    assert np.abs(coupled.u.x.array - twin.u.x.array).max() <= 1e-10 * np.abs(twin.u.x.array).max()
    last = np.array(residuals[-4:])  # the final load step's Newton residuals
    assert last[-1] < 1e-10 * last[0] or last[-1] < 1e-13
    nonzero = last[last > 1e-13]
    if len(nonzero) >= 3:
        assert nonzero[-1] / nonzero[-2] ** 2 < 1e2 * max(1.0, nonzero[-2] / nonzero[-3] ** 2)


def test_cell_placement_depends_on_the_cell_number_point_and_seed_only():
    ids = network_assignment("cell", np.array([5, 0, 17]), 8, 7, seed=3)
    again = network_assignment("cell", np.array([17, 5]), 8, 7, seed=3)
    assert np.array_equal(ids[16:24], again[:8]) and np.array_equal(ids[:8], again[8:])
    assert ids.min() >= 0 and ids.max() < 7 and len(np.unique(ids)) > 3
    assert not np.array_equal(ids, network_assignment("cell", np.array([5, 0, 17]), 8, 7, seed=4))
    with pytest.raises(ValueError, match="placement must be one of"):
        network_assignment("random", np.array([5]), 8, 7)


def test_position_placement_depends_on_the_point_and_the_seed_only():
    rng = np.random.default_rng(0)
    points = rng.uniform(0.0, 75.0, (4000, 3))
    cells = np.arange(500)  # 8 points each; their numbers are not used by the "position" rule

    def place(p, seed=3):
        return network_assignment("position", cells, 8, 7, seed=seed, positions=p)

    ids = place(points)
    order = rng.permutation(len(points))  # another partition or numbering: the same networks
    assert np.array_equal(place(points[order]), ids[order])
    # round-off of the coordinates (two meshes built along different extrusions) changes nothing
    assert np.array_equal(place(points * (1 + 1e-15)), ids)
    counts = np.bincount(ids, minlength=7)
    assert ids.min() >= 0 and ids.max() < 7 and counts.min() > 0.8 * len(points) / 7
    assert np.mean(ids != place(points, seed=4)) > 0.7  # a new draw for another seed


def test_position_placement_puts_the_same_networks_in_both_layouts_refined_patch():
    placed = []
    for layout in ("tensor", "local"):
        gel = build_gel_mesh(GelGeometry(thickness=30.0, layout=layout))
        points = gauss_points(gel.mesh)
        where = points.positions
        g = gel.geometry
        patch = (where[:, 0] < g.refined_length) & (where[:, 1] > g.thickness - g.refined_depth)
        ids = network_assignment("position", points.original, len(points.reference), 50, seed=0, positions=where)
        pairs = np.column_stack([np.round(where[patch], 6), ids[patch]])
        placed.append(np.concatenate(MPI.COMM_WORLD.allgather(pairs)))
    tensor, local = (p[np.lexsort(p.T[::-1])] for p in placed)
    assert len(tensor) == 40 * 9 * 8 and np.array_equal(tensor, local)


def small_gel(comm):
    return build_gel_mesh(GelGeometry(thickness=4.0, length=20.0, refined_length=16.0, fa_start=6.0,
                                      fa_end=10.0, fine_size=2.0, coarse_size=4.0, refined_depth=2.0), comm)


def delaunay_library():
    networks, _ = generate("delaunay", 4, seed=9)
    return CompiledLibrary(networks)


def fa_displacement(comm, library, options=None, steps=2, force=1.0, fibers=FIBERS, parameters=None):
    gel = small_gel(comm)
    dirichlet, loads = gel_traction(gel, force)
    material = NetworkStress(gel.mesh, library, fibers, MATRIX, options)
    problem = HyperelasticProblem(gel.mesh, material, dirichlet, loads, parameters)
    solve_load_path(problem, steps=steps, max_cutbacks=2)
    V = problem.V
    blocks = fem.locate_dofs_geometrical(V, gel.top_fa_marker())
    blocks = blocks[blocks < V.dofmap.index_map.size_local]
    u = np.linalg.norm(problem.u.x.array.reshape(-1, 3)[blocks], axis=1)
    return comm.allreduce(u.sum(), op=MPI.SUM) / comm.allreduce(len(u), op=MPI.SUM), problem


@pytest.mark.parametrize("start", ["committed", "first_iterate", "second_iterate"])
def test_network_traction_same_on_one_and_two_ranks(start):
    library = delaunay_library()
    options = SolverOptions(start=start)
    here, _ = fa_displacement(MPI.COMM_WORLD, library, options)
    serial, _ = fa_displacement(MPI.COMM_SELF, library, options)
    assert here > 0
    assert abs(here - serial) <= 1e-8 * serial


def test_network_failure_cuts_back_then_stops_with_last_state(caplog):
    library = delaunay_library()
    with pytest.raises(ConvergenceError) as err:
        fa_displacement(MPI.COMM_WORLD, library, SolverOptions(max_iterations=1, predictor=False))
    assert err.value.last_converged_load == 0.0
    assert "residual was not finite" in str(err.value)  # not a misleading "residual 0"
    if MPI.COMM_WORLD.rank == 0:  # each rejected iterate says why
        rejected = [r.getMessage() for r in caplog.records if "macro iterate rejected" in r.getMessage()]
        assert len(rejected) >= 3 and all("network(s) did not converge" in m for m in rejected)


def growth_library():
    networks, _ = generate("growth", 4, seed=9)
    return CompiledLibrary(networks)


GROWTH_FIBERS = FiberParameters(EfAf=21.2, B=0.2, volume_fraction=0.005, fiber_radius=0.05)
GROWTH_SOLVER = SolverOptions(stress_rtol=1e-6, max_iterations=300, fallback_tether=1e-6)


def test_network_residual_is_a_function_of_u_alone():
    """Growth networks are floppy: warm-started from the previous iterate, their stress
    depended on the sequence of iterates.  Now P(u₁) is the same bit for bit whether
    u₂ was evaluated in between or not, and commit takes the state of the last one."""
    domain = box()
    material = NetworkStress(domain, growth_library(), GROWTH_FIBERS, MATRIX, GROWTH_SOLVER)
    problem = HyperelasticProblem(domain, material, lambda V: ([], lambda load: None))
    shapes = [lambda X, a=a: np.vstack([a * X[1], -0.3 * a * X[1], 0 * X[0]]) for a in (0.05, 0.08)]
    problem.u.interpolate(shapes[0])
    assert material.update()
    first = material._P.x.array.copy()
    problem.u.interpolate(shapes[1])
    assert material.update()
    problem.u.interpolate(shapes[0])
    assert material.update()
    assert material.evaluations == 3 and np.array_equal(material._P.x.array, first)
    assert material.update() and material.evaluations == 3  # unchanged u: not evaluated again


def test_first_iterate_start_is_the_steps_first_moved_state_until_commit_or_rollback():
    """SolverOptions.start = "first_iterate": the first update that moves the networks (not
    u = 0, where F = I) becomes the start of the step's later ones, so P is again a function
    of u from then on (bit for bit at a repeated u); rollback returns to the committed start
    (the first answer at u₁ again), and so does commit, for the next step's first update."""
    domain = box()
    solver = dataclasses.replace(GROWTH_SOLVER, start="first_iterate")
    material = NetworkStress(domain, growth_library(), GROWTH_FIBERS, MATRIX, solver)
    problem = HyperelasticProblem(domain, material, lambda V: ([], lambda load: None))
    shapes = [lambda X, a=a: np.vstack([a * X[1], -0.3 * a * X[1], 0 * X[0]]) for a in (0.0, 0.05, 0.052, 0.06)]

    def evaluate(shape):
        problem.u.interpolate(shapes[shape])
        assert material.update()
        return material._P.x.array.copy(), MPI.COMM_WORLD.allreduce(int(material.last_report.iterations.sum()))

    assert evaluate(0)[1] == 0 and not material.model.rebased  # F = I: nothing moved, not the start
    first, cold = evaluate(1)
    assert material.model.rebased
    second, warm = evaluate(2)
    assert warm < cold
    assert np.array_equal(evaluate(3)[0], evaluate(3)[0]) and np.array_equal(evaluate(2)[0], second)
    problem.rollback()
    assert np.array_equal(evaluate(1)[0], first)  # from the committed state again
    evaluate(2)
    problem.commit()
    assert not material.model.rebased


def test_second_iterate_start_moves_the_start_once_more_then_stays():
    """SolverOptions.start = "second_iterate": the step's second update that moves the
    networks becomes the start of the rest, so an iterate next to it costs fewer network
    iterations than from the first one's state ("first_iterate"); P is a function of u from
    then on (bit for bit at a repeated u), and rollback and commit return to the committed
    start (the first answer at u₁ again)."""
    domain = box()
    shapes = [lambda X, a=a: np.vstack([a * X[1], -0.3 * a * X[1], 0 * X[0]]) for a in (0.0, 0.05, 0.07, 0.0701)]
    runs = {}
    for start in ("first_iterate", "second_iterate"):
        solver = dataclasses.replace(GROWTH_SOLVER, start=start)
        material = NetworkStress(domain, growth_library(), GROWTH_FIBERS, MATRIX, solver)
        problem = HyperelasticProblem(domain, material, lambda V: ([], lambda load: None))

        def evaluate(shape):
            problem.u.interpolate(shapes[shape])
            assert material.update()
            return material._P.x.array.copy(), MPI.COMM_WORLD.allreduce(int(material.last_report.iterations.sum()))

        assert evaluate(0)[1] == 0 and material.model.rebases == 0  # F = I: nothing moved
        first = evaluate(1)[0]
        second = evaluate(2)[0]
        assert material.model.rebases == (1 if start == "first_iterate" else 2)
        near = evaluate(3)
        assert np.array_equal(evaluate(2)[0], evaluate(2)[0]) and np.array_equal(evaluate(3)[0], near[0])
        assert material.model.rebases == (1 if start == "first_iterate" else 2)  # no third start
        runs[start] = first, second, near
        problem.rollback()
        assert material.model.rebases == 0 and np.array_equal(evaluate(1)[0], first)
        evaluate(2)
        problem.commit()
        assert material.model.rebases == 0
    # the same first two answers (each from the state before it), then the nearer start
    assert all(np.array_equal(a, b) for a, b in zip(runs["first_iterate"][:2], runs["second_iterate"][:2]))
    assert 0 < runs["second_iterate"][2][1] < runs["first_iterate"][2][1]
    change = np.abs(runs["second_iterate"][2][0] - runs["first_iterate"][2][0]).max()
    assert change <= 1e-4 * np.abs(runs["first_iterate"][2][0]).max()  # within the stress tolerance's reach


def test_tightened_growth_networks_resolve_their_stress_further_then_relax():
    """MaterialLifecycle.tighten: growth networks converged on their stress get stress_rtol × 1e-2
    once (the same u re-evaluated, to another stress within the looser tolerance), then
    the scene's tolerance back (the first answer again, bit for bit: from the committed
    state); Delaunay networks, converged on their force, have nothing to tighten."""
    domain = box()
    material = NetworkStress(domain, growth_library(), GROWTH_FIBERS, MATRIX, GROWTH_SOLVER)
    assert isinstance(material, MaterialLifecycle)
    problem = HyperelasticProblem(domain, material, lambda V: ([], lambda load: None))
    problem.u.interpolate(lambda X: np.vstack([0.08 * X[1], -0.024 * X[1], 0 * X[0]]))
    assert material.update()
    loose = material._P.x.array.copy()
    assert problem.tighten_material() and not problem.tighten_material()  # once
    assert material.model.options.stress_rtol == pytest.approx(1e-8)
    assert material.update() and material.evaluations == 2  # the same u, evaluated again
    tight = material._P.x.array.copy()
    change = np.abs(tight - loose).max() / np.abs(tight).max()
    assert 0.0 < change <= 1e-5, change  # moved, within the loose tolerance's reach
    problem.relax_material()
    assert material.model.options == GROWTH_SOLVER
    assert material.update() and np.array_equal(material._P.x.array, loose)
    delaunay = NetworkStress(domain, delaunay_library(), FIBERS, MATRIX)
    assert not delaunay.tighten()


def test_stability_tangent_swaps_in_the_positive_part_at_networks_left_at_a_saddle_and_back():
    """The saddle test reads the positive part of the tangent at the networks left at a
    saddle (here two points marked so by hand), Newton the exact one again afterwards, bit
    for bit; switching it on twice would lose the exact tangent, so it is refused."""
    from fenicsfiber.networks.stress_measures import positive_part

    domain = box()
    material = NetworkStress(domain, delaunay_library(), FIBERS, MATRIX)
    problem = HyperelasticProblem(domain, material, lambda V: ([], lambda load: None))
    problem.u.interpolate(lambda X: np.vstack([-0.1 * X[0], 0.05 * X[1], 0 * X[0]]))
    assert material.update()
    dP = material._dP.x.array.reshape(-1, 81)
    exact = dP.copy()
    material._stuck = material._slots[:2]
    material.stability_tangent(True)
    expected = positive_part(exact[material._stuck].reshape(-1, 3, 3, 3, 3)).reshape(-1, 81)
    assert np.array_equal(dP[material._stuck], expected) and not np.array_equal(expected, exact[material._stuck])
    others = np.setdiff1d(np.arange(len(dP)), material._stuck)
    assert np.array_equal(dP[others], exact[others])
    with pytest.raises(RuntimeError, match="twice"):
        material.stability_tangent(True)
    material.stability_tangent(False)
    assert np.array_equal(dP, exact)


@pytest.mark.parametrize("stress_rtol, snes_rtol, u_bound, stress_bound, start",
                         [(1e-6, 1e-5, 1e-6, 1e-6, "committed"), (1e-9, 1e-8, 1e-9, 1e-8, "committed"),
                          (1e-6, 1e-5, 1e-6, 1e-6, "first_iterate"), (1e-6, 1e-5, 1e-6, 1e-6, "second_iterate")])
def test_growth_traction_on_one_and_two_ranks_agrees_to_the_tolerances(stress_rtol, snes_rtol, u_bound,
                                                                        stress_bound, start):
    """Growth networks on 1 and 2 ranks.  With every network starting from the committed
    state the macro residual is a function of u; what still differs is where each solve
    stops: a round-off change of F (another partition's assembly order) can flip a
    floppy network's stopping test or line search, which moves its stress along the
    near-flat set of its equilibria.  Measured: at the growth demo's tolerances (1e-6 /
    1e-5) ū_FA 3.6e-8 and the gel's summed network stress 7.9e-8 apart (warm starts from
    the last iterate gave 2.4e-6 in ū_FA; starting each step's later solves from its first
    iterate's state, start = "first_iterate", 7.9e-9 and 5.3e-8); at 1e-9 / 1e-8
    ū_FA 2.7e-11 and the stress 3.6e-10 (σ1_FA 1.6e-10; twice the time) on one machine,
    1.8e-10 and 2.5e-9 on another (the same code and library: the round-off that the
    floppy networks amplify depends on the CPU), hence bounds of 1e-9 / 1e-8, still 50×
    below the loose case's and 2000× below the warm starts'.  Tighter
    does not help: network force tolerances of 1e-10 gave 8e-9 / 4.9e-8, stress_rtol
    1e-10 / 1e-11 with snes_rtol 1e-9 3.2e-8 / 3.2e-11 in ū_FA (a cut-back on one side
    only, then another branch), and a macro tolerance of 1e-10 stagnates at 2–4e-7 of the
    load — the floor of the networks' non-unique equilibria, not of a tolerance."""
    if MPI.COMM_WORLD.size == 1:
        pytest.skip("compares a 2-rank run with a serial one: run under mpirun -n 2")
    library = growth_library()
    solver = dataclasses.replace(GROWTH_SOLVER, stress_rtol=stress_rtol, start=start)
    options = dict(options=solver, steps=2, force=3.0, parameters={"petsc_options": {"snes_rtol": snes_rtol}})
    here, parallel = fa_displacement(MPI.COMM_WORLD, library, fibers=GROWTH_FIBERS, **options)
    serial, alone = fa_displacement(MPI.COMM_SELF, library, fibers=GROWTH_FIBERS, **options)
    assert here > 0
    assert abs(here - serial) <= u_bound * serial
    # the networks' stress summed over every Gauss point of the gel (partition-independent)
    total = MPI.COMM_WORLD.allreduce(parallel.material.cauchy_gauss().sum(axis=0), op=MPI.SUM)
    total_serial = alone.material.cauchy_gauss().sum(axis=0)
    assert np.abs(total - total_serial).max() <= stress_bound * np.abs(total_serial).max()
