import numpy as np
import pytest
import ufl
from dolfinx import fem, mesh as dmesh
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI
from petsc4py import PETSc

from conftest import affine
from fenicsfiber.errors import ConvergenceError, SceneError
from fenicsfiber.materials import NeoHookean, Yeoh
from fenicsfiber.mesh import GelGeometry, build_gel_mesh
from fenicsfiber.problem import HyperelasticProblem, solve_load_path
from fenicsfiber.problem.loads import gel_traction


def small_gel(thickness=6.0):
    return build_gel_mesh(GelGeometry(thickness=thickness, length=30.0, refined_length=18.0,
                                      fine_size=1.5, coarse_size=6.0))


def coarse_gel(comm=None):
    """The full-size gel on the coarse mesh (fine 1.5 µm, coarse 8 µm)."""
    return build_gel_mesh(GelGeometry(fine_size=1.5, coarse_size=8.0), comm)


def whole_boundary_affine(domain, F):
    def dirichlet(V):
        domain.topology.create_connectivity(2, 3)
        facets = dmesh.exterior_facet_indices(domain.topology)
        g = fem.Function(V)
        g.interpolate(affine(F))
        return [fem.dirichletbc(g, fem.locate_dofs_topological(V, 2, facets))], lambda load_factor: None
    return dirichlet


def assemble(form):
    vec = fem_petsc.assemble_vector(fem.form(form))
    vec.ghostUpdate(addv=fem_petsc.PETSc.InsertMode.ADD, mode=fem_petsc.PETSc.ScatterMode.REVERSE)
    return vec


@pytest.mark.parametrize("material", [Yeoh(), NeoHookean()])
def test_reduced_residual_equals_parts_assembled_apart(material):
    """Guards the FFCx mixed-degree pitfall: combined form == separately compiled parts."""
    gel = small_gel()
    problem = HyperelasticProblem(gel.mesh, material, lambda V: ([], lambda l: None))
    rng = np.random.default_rng(0)
    problem.u.interpolate(lambda X: 0.05 * np.sin(X[[1, 2, 0]] / 3.0) + 0.02 * rng.standard_normal(X.shape))
    v = ufl.TestFunction(problem.V)
    W_full, W_red = material.energy_parts(ufl.grad(problem.u))
    full = ufl.derivative(W_full * ufl.dx(metadata={"quadrature_degree": 2}), problem.u, v)
    red = ufl.derivative(W_red * ufl.dx(metadata={"quadrature_degree": 1}), problem.u, v)
    expected = assemble(full)
    expected.axpy(1.0, assemble(red))
    combined = problem.internal_force()
    diff = combined.copy()
    diff.axpy(-1.0, expected)
    assert diff.norm() <= 1e-12 * expected.norm()
    problem.destroy()


def test_jacobian_matches_finite_differences():
    gel = small_gel()
    problem = HyperelasticProblem(gel.mesh, Yeoh(), lambda V: ([], lambda l: None))
    problem.u.interpolate(lambda X: np.vstack([0.1 * X[1] / 6.0, 0.02 * X[0] / 30.0, 0 * X[0]]))
    A = fem_petsc.assemble_matrix(problem.jacobian_form)
    A.assemble()
    direction = problem.u.x.petsc_vec.duplicate()
    direction.setRandom()
    direction.ghostUpdate(addv=fem_petsc.PETSc.InsertMode.INSERT, mode=fem_petsc.PETSc.ScatterMode.FORWARD)
    Jd = direction.duplicate()
    A.mult(direction, Jd)
    base = problem.u.x.array.copy()
    eps = 1e-6

    def residual_at(sign):
        problem.u.x.petsc_vec.axpy(sign * eps, direction)
        problem.u.x.scatter_forward()
        r = problem.internal_force()
        problem.u.x.array[:] = base
        return r

    fd = residual_at(+1.0)
    fd.axpy(-1.0, residual_at(-1.0))
    fd.scale(1.0 / (2 * eps))
    fd.axpy(-1.0, Jd)
    assert fd.norm() <= 1e-6 * Jd.norm()
    problem.destroy()


@pytest.mark.parametrize("integration", ["full", "reduced"])
def test_patch_test_reproduces_homogeneous_deformation(integration):
    gel = small_gel()
    F = np.array([[1.05, 0.10, 0.0], [0.02, 0.97, 0.03], [0.0, -0.04, 1.01]])
    problem = HyperelasticProblem(gel.mesh, Yeoh(), whole_boundary_affine(gel.mesh, F),
                                  parameters={"volumetric_integration": integration})
    history = solve_load_path(problem, steps=2)
    assert history[-1].load_factor == 1.0
    X = problem.V.tabulate_dof_coordinates()
    exact = X @ (F - np.eye(3)).T
    assert np.abs(problem.u.x.array.reshape(-1, 3) - exact).max() < 1e-10
    problem.destroy()


def monitored_traction_problem(force):
    """The small gel under ``force`` nN, with every Newton residual norm recorded."""
    gel = small_gel()
    dirichlet, loads = gel_traction(gel, force)
    problem = HyperelasticProblem(gel.mesh, Yeoh(), dirichlet, loads)
    residuals = []
    problem._snes.setMonitor(lambda snes, it, norm: residuals.append(norm))
    return problem, residuals


def test_newton_converges_quadratically_on_traction_problem():
    problem, residuals = monitored_traction_problem(6.0)
    problem.set_load(0.5)
    converged, iterations, _ = problem.solve()
    assert converged and iterations <= 6
    r = np.array(residuals)
    assert r[-1] < 1e-12 * r[0]
    # quadratic: r_{k+1} <= C r_k^2 over the last two iterations (linear would give ~1e5 here)
    assert np.all(r[-2:] / r[-3:-1] ** 2 < 10.0), r
    problem.destroy()


def test_extrapolated_start_gives_the_same_solution_in_fewer_iterations():
    gel = small_gel()
    dirichlet, loads = gel_traction(gel, 6.0)
    solutions, iterations = [], []
    for extrapolate in (False, True):
        problem = HyperelasticProblem(gel.mesh, Yeoh(), dirichlet, loads,
                                      {"petsc_options": {"snes_rtol": 1e-6, "snes_atol": 1e-8}})
        history = solve_load_path(problem, steps=4, extrapolate=extrapolate)
        solutions.append(problem.u.x.array.copy())
        iterations.append(sum(r.iterations for r in history))
        problem.destroy()
    assert np.abs(solutions[1] - solutions[0]).max() <= 1e-7 * np.abs(solutions[0]).max()
    assert iterations[1] <= iterations[0] - 2, iterations  # measured: 13 against 16


def test_real_solver_failure_keeps_last_converged_state():
    gel = small_gel()
    dirichlet, loads = gel_traction(gel, 6.0)
    problem = HyperelasticProblem(gel.mesh, Yeoh(), dirichlet, loads,
                                  {"petsc_options": {"snes_max_it": 1}})
    with pytest.raises(ConvergenceError) as err:
        solve_load_path(problem, steps=1, max_cutbacks=1)
    assert err.value.last_converged_load == 0.0
    assert np.all(problem.u.x.array == 0.0)
    problem.destroy()


# --- scale-aware convergence, globalisation, options ------------------------------------

def fa_mean_displacement(problem, gel):
    V = problem.V
    blocks = fem.locate_dofs_geometrical(V, gel.top_fa_marker())
    blocks = blocks[blocks < V.dofmap.index_map.size_local]
    u = np.linalg.norm(problem.u.x.array.reshape(-1, 3)[blocks], axis=1)
    comm = gel.mesh.comm
    return comm.allreduce(u.sum(), op=MPI.SUM) / comm.allreduce(len(u), op=MPI.SUM)


def traction_run(force, material=Yeoh(), steps=5, gel=None, parameters=None):
    gel = gel or small_gel()
    dirichlet, loads = gel_traction(gel, force)
    problem = HyperelasticProblem(gel.mesh, material, dirichlet, loads, parameters)
    history = solve_load_path(problem, steps=steps)
    u = fa_mean_displacement(problem, gel)
    problem.destroy()
    return u, history


def test_stiffness_and_force_scaled_together_give_the_same_displacement():
    """Every modulus ×1000 with the force ×1000 is the same problem in other units: the
    displacement agrees to ≤ 1e-8 (a fixed absolute tolerance stalled, or stopped early)."""
    base, _ = traction_run(6.0)
    stiff = Yeoh(C10=130.0, C20=120.0, C30=125.0, nu=0.49)
    scaled, _ = traction_run(6000.0, stiff)
    assert abs(scaled - base) <= 1e-8 * base
    # the same stiffness at the paper's force is the paper's stiffness at force / 1000, exactly
    small, _ = traction_run(6.0e-3)
    stiff_only, _ = traction_run(6.0, stiff)
    assert abs(stiff_only - small) <= 1e-8 * small


def test_tiny_forces_scale_linearly():
    """Force ×1e-6 and ×1e-7 (and 1e-9 nN in all): displacement / force agrees to ≤ 1e-6.
    (With snes_atol = 1e-10 nN the 1e-9 nN run stopped at once, 20 % off.)"""
    ratios = [traction_run(force)[0] / force for force in (6.0e-6, 6.0e-7, 1e-9)]
    assert max(ratios) - min(ratios) <= 1e-6 * ratios[0]


def test_superlu_dist_repeats_bit_for_bit_and_agrees_with_mumps():
    """The README's recipe for multi-rank runs that repeat bit for bit: MUMPS's parallel
    factorisation does not (measured on 2 ranks: the continuum at h = 200 µm gave three
    different nodal σ1_FA in three runs, the growth demo at h = 10 µm four network
    iteration counts in four), SuperLU_DIST does (11 runs of the former, 2 of the latter,
    identical).  Two solves of the same problem with it give the same u to the last bit,
    and the same answer as MUMPS to the Newton tolerance."""
    gel = coarse_gel()

    def solve(petsc_options):
        dirichlet, loads = gel_traction(gel, 6.0)
        problem = HyperelasticProblem(gel.mesh, Yeoh(), dirichlet, loads, {"petsc_options": petsc_options})
        solve_load_path(problem, steps=2)
        u = problem.u.x.array.copy()
        problem.destroy()
        return u

    superlu = {"pc_factor_mat_solver_type": "superlu_dist"}
    first, second, mumps = solve(superlu), solve(superlu), solve({})
    comm = gel.mesh.comm
    assert comm.allreduce(bool(np.array_equal(first, second)), op=MPI.LAND)
    scale = comm.allreduce(np.abs(mumps).max(), op=MPI.MAX)
    assert comm.allreduce(np.abs(first - mumps).max(), op=MPI.MAX) <= 1e-8 * scale


def test_large_force_is_path_independent():
    """10× the cell force on the coarse gel (ū 6.6 µm, 0.4 of 10 × the 6 nN answer: stiffening):
    1, 2 and 5 load steps reach the same state (hyperelastic: the answer may not depend on
    the load path beyond the tolerance)."""
    answers = [traction_run(60.0, steps=n, gel=coarse_gel()) for n in (1, 2, 5)]
    assert all(history[-1].load_factor == pytest.approx(1.0) for _, history in answers)
    one, two, five = (u for u, _ in answers)
    assert one < 0.5 * 10 * 1.65  # far into the nonlinear range (6 nN: ū 1.65 µm)
    assert abs(one - five) <= 1e-8 * five and abs(two - five) <= 1e-8 * five


def test_saddles_are_rejected_so_the_load_path_does_not_choose_the_answer():
    """15× the force (90 nN) on the coarse gel: 3 and 5 load steps used to converge to a
    second equilibrium, ū_FA 8.1157 against the 8.1788 µm of 1, 2, 8, 20 steps.  It is a
    saddle of the energy (2 negative eigenvalues of the tangent; its total potential is
    2.04 nN·µm higher), so the solve is now rejected there and the step cut back: every
    step count reaches the stable state."""
    answers = {n: traction_run(90.0, steps=n, gel=coarse_gel()) for n in (2, 3, 5)}
    assert all(history[-1].load_factor == pytest.approx(1.0) for _, history in answers.values())
    assert sum(r.cutbacks for r in answers[3][1]) >= 1  # the saddle was met and left
    u = {n: value for n, (value, _) in answers.items()}
    assert abs(u[3] - u[2]) <= 1e-8 * u[2] and abs(u[5] - u[2]) <= 1e-8 * u[2]


def test_tangent_inertia_counts_the_negative_eigenvalues():
    """At the saddle of the test above (reached with the check off), the LDLᵀ inertia
    against the eigenvalues of the dense free-dof tangent (serial: scipy)."""
    import scipy.linalg

    from fenicsfiber.problem.inertia import TangentInertia

    gel = coarse_gel(MPI.COMM_SELF)
    problem = HyperelasticProblem(gel.mesh, Yeoh(), *gel_traction(gel, 90.0), {"reject_saddles": False})
    solve_load_path(problem, steps=3)
    A = fem_petsc.assemble_matrix(problem.jacobian_form, bcs=problem.bcs)
    A.assemble()
    inertia = TangentInertia(MPI.COMM_SELF)
    counted = inertia.negative_eigenvalues(A)
    inertia.destroy()
    K = A.convert("dense").getDenseArray()  # (in place: after the factorisation)
    fixed = np.unique(np.concatenate([bc.dof_indices()[0] for bc in problem.bcs]))
    free = np.setdiff1d(np.arange(K.shape[0]), fixed)
    eigenvalues = scipy.linalg.eigvalsh(K[np.ix_(free, free)])
    A.destroy()
    problem.destroy()
    assert counted == int((eigenvalues < 0).sum()) == 2  # the saddle of the test above
    assert eigenvalues[2] > 1e-3 * abs(eigenvalues[0])  # not a near-zero one counted by round-off


def test_newton_step_that_inverts_elements_is_damped():
    """A full Newton step from rest under 30× the force would invert elements at the focal
    adhesion: the step is halved instead, and ``diagnosis`` says where."""
    problem, seen = monitored_traction_problem(180.0)
    problem.set_load(0.3)
    problem.solve()
    assert problem.diagnosis is not None and "inverts elements" in problem.diagnosis
    assert all(np.isfinite(seen))  # no iterate with an inverted element was ever evaluated
    problem.destroy()


def test_failure_message_names_the_most_distorted_element():
    gel = small_gel()
    dirichlet, loads = gel_traction(gel, 180.0)
    problem = HyperelasticProblem(gel.mesh, Yeoh(), dirichlet, loads, {"petsc_options": {"snes_max_it": 3}})
    with pytest.raises(ConvergenceError, match=r"min det F = [0-9.e-]+ in the cell centred at \(") as err:
        solve_load_path(problem, steps=1, max_cutbacks=2)
    assert err.value.last_converged_load < 1.0
    problem.destroy()


def test_petsc_options_do_not_leak_into_the_next_problem():
    gel = small_gel()
    dirichlet, loads = gel_traction(gel, 6.0)
    first = HyperelasticProblem(gel.mesh, Yeoh(), dirichlet, loads,
                                {"petsc_options": {"snes_divergence_tolerance": 5.0}})
    second = HyperelasticProblem(gel.mesh, Yeoh(), dirichlet, loads)
    assert first._snes.getDivergenceTolerance() == 5.0
    assert second._snes.getDivergenceTolerance() != 5.0
    assert not any(key.startswith("fenicsfiber_") for key in PETSc.Options().getAll())
    first.destroy()
    second.destroy()


def test_full_integration_of_a_nearly_incompressible_material_is_refused():
    gel = small_gel()
    dirichlet, loads = gel_traction(gel, 6.0)
    with pytest.raises(SceneError, match=r"material.nu = 0.4999 >= 0.499 .*locks"):
        HyperelasticProblem(gel.mesh, Yeoh(nu=0.4999), dirichlet, loads, {"volumetric_integration": "full"})
    HyperelasticProblem(gel.mesh, Yeoh(nu=0.4999), dirichlet, loads).destroy()  # reduced: fine


def test_an_overflowing_reaction_never_makes_the_tolerance_infinite():
    """A wild iterate can overflow the reaction norm (the load scale) while the residual
    norm, whose Dirichlet rows hold x − g, stays finite: that must diverge, not converge."""
    gel = small_gel()
    dirichlet, loads = gel_traction(gel, 6.0)
    problem = HyperelasticProblem(gel.mesh, Yeoh(), dirichlet, loads)
    problem._convergence.load_scale = np.inf
    reason = problem._convergence(problem._snes, 1, (1.0, 1.0, 1e-3))
    assert reason == PETSc.SNES.ConvergedReason.DIVERGED_FUNCTION_NANORINF
    problem.destroy()


DESTROY_WITH_A_REFERENCE_ON_ONE_RANK = """
from mpi4py import MPI
from fenicsfiber.materials import Yeoh
from fenicsfiber.mesh import GelGeometry, build_gel_mesh
from fenicsfiber.problem import HyperelasticProblem, solve_load_path
from fenicsfiber.problem.loads import gel_traction
gel = build_gel_mesh(GelGeometry(thickness=6.0, length=30.0, refined_length=18.0, fine_size=1.5, coarse_size=6.0))
problem = HyperelasticProblem(gel.mesh, Yeoh(), *gel_traction(gel, 6.0))
solve_load_path(problem, steps=1)  # MUMPS holds a factor now
if MPI.COMM_WORLD.rank == 0:
    problem._snes.incRef()  # another holder of the solver, on one rank only
problem.destroy()
through = MPI.COMM_WORLD.gather(MPI.COMM_WORLD.rank)  # every rank got past destroy
if MPI.COMM_WORLD.rank == 0:
    print("destroyed on ranks", sorted(through))
"""


def test_destroy_is_collective_whatever_else_holds_the_solver():
    """A PETSc destroy only drops a reference: where something kept the SNES alive on one
    rank, the other rank freed MUMPS's factor in a broadcast nobody answered, and the job
    hung (a 2-rank `compare` did, after a 55-step Delaunay run).  Run in a job of its own
    under a time limit, so that a regression fails instead of hanging the suite."""
    import subprocess
    import sys

    from conftest import REPO, clean_env

    if MPI.COMM_WORLD.size > 1:
        pytest.skip("starts its own 2-rank job; run by the serial suite")
    done = subprocess.run([str(REPO / ".venv" / "bin" / "mpirun"), "-n", "2", sys.executable, "-c",
                           DESTROY_WITH_A_REFERENCE_ON_ONE_RANK], env=clean_env(), capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "destroyed on ranks [0, 1]" in done.stdout.splitlines()


def test_the_effective_stiffness_holds_from_the_smallest_loads_to_the_cell_force(shared_tmp):
    """The coarse continuum gel at 6e-20 nN answered u = 3.5e-16 µm (K_eff 8.6e-5 kPa
    against 1.47), the same at 6e-30 and 1e-300: the round-off floor of the convergence
    test accepted u ≈ 0, and the stress written with F = I + ∇u could not hold a
    smaller strain anyway."""
    from conftest import REPO
    from fenicsfiber.scenes import load_scene
    from fenicsfiber.scenes.runner import run_traction

    stiffness = {}
    for force in (6e-20, 6e-16, 6e-12, 6e-8, 6e-4, 6.0):
        scene = load_scene(REPO / "demos" / "continuum_sweep.toml", {
            "geometry.fine_size": 1.5, "loading.steps": 5, "loading.total_force": force, "output.xdmf": False,
            "output.pictures": False, "output.directory": str(shared_tmp / f"f{force:g}")})
        metrics = run_traction(scene, progress=False)
        assert metrics["fa_displacement_mean_um"] > 0
        stiffness[force] = metrics["effective_stiffness_kPa"]
    linear = stiffness[6e-20]
    assert linear == pytest.approx(1.4696343, rel=1e-6)  # the coarse gel's small-strain stiffness
    for force in (6e-16, 6e-12, 6e-8):
        assert stiffness[force] == pytest.approx(linear, rel=1e-12), force
    # the first nonlinear terms, O(load): 3.6e-6 of it at 6e-4 nN; the gel stiffens at 6 nN
    assert 1e-7 < stiffness[6e-4] / linear - 1 < 1e-5
    assert stiffness[6.0] / linear == pytest.approx(1.241, abs=2e-3)


def test_a_load_too_small_for_a_stress_formed_from_F_is_refused_with_its_reason():
    """A stress supplied at the Gauss points is computed from F = I + ∇u: below some load
    it cannot be resolved, and the solve says so instead of returning u ≈ 0."""
    import sys

    from conftest import REPO

    sys.path.insert(0, str(REPO / "demos"))
    import plugin_microscale_model as demo

    from fenicsfiber.problem.convergence import UnresolvableLoad

    with pytest.raises(UnresolvableLoad, match=r"raise the load .* at least [\d.e+]+-fold"):
        demo.solve(demo.plugged, force=6e-20)
    u, _, problem = demo.solve(demo.plugged, force=6e-4)  # resolved: the linear response
    u_twin, _, twin = demo.solve(lambda mesh: NeoHookean(G=demo.G, nu=demo.NU), force=6e-4)
    assert demo.norm(u - u_twin) <= 1e-8 * demo.norm(u_twin)
    problem.destroy()
    twin.destroy()
