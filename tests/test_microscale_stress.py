"""MicroscaleStress: any MicroscaleModel as the macro problem's stress (the plug-in path).

The plug-in is the demo's (demos/plugin_microscale_model.py): a compressible neo-Hookean
law written in plain numpy, its own τ and dτ/dF, independent of the package's UFL energy.
Its twin is ``materials.NeoHookean`` integrated by UFL with the same full 2×2×2 rule: the
same residual and Jacobian must give the same Newton path and the same displacement.
A subclass here adds what the contract tests need: rebases asked for, failed points."""

import sys

import numpy as np
import pytest
import ufl
from conftest import REPO, term_against_twin
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from fenicsfiber.coupling import MicroscaleStress, gauss_points
from fenicsfiber.errors import ConvergenceError
from fenicsfiber.materials import NeoHookean
from fenicsfiber.problem import HyperelasticProblem
from fenicsfiber.problem.loads import gel_traction
from fenicsfiber.problem.protocols import MicroscaleModel, QuadraturePointMaterial

sys.path.insert(0, str(REPO / "demos"))
import plugin_microscale_model as demo  # noqa: E402

G, NU = demo.G, demo.NU


class ProbedNeoHookean(demo.NumpyNeoHookean):
    """The demo's model, counting its calls; ``rebases`` > 0 asks for that many rebases per
    load step, and ``fail_at`` makes that point's stress NaN on rank 0 from ``fail_after``
    evaluations on, listed in the report's failures or (a faulty model) not."""

    def __init__(self, points, rebases=0, fail_at=None, fail_after=0, reports_failure=True):
        super().__init__(points)
        self.rebases, self.fail_at, self.fail_after = rebases, fail_at, fail_after
        self.reports_failure = reports_failure
        self.calls = {"evaluate": 0, "commit": 0, "rollback": 0, "rebase": 0}
        self._taken = 0

    def evaluate(self, F):
        self.calls["evaluate"] += 1
        tau, dtau, report = super().evaluate(F)
        if self.fail_at is not None and MPI.COMM_WORLD.rank == 0 and self.calls["evaluate"] > self.fail_after:
            tau[self.fail_at] = np.nan
            report.failures = [(self.fail_at, np.inf)] if self.reports_failure else []
        return tau, dtau, report

    def commit(self):
        self.calls["commit"] += 1
        super().commit()
        self._taken = 0

    def rollback(self):
        self.calls["rollback"] += 1
        self._taken = 0

    def rebase(self):
        self.calls["rebase"] += 1
        self._taken += 1

    @property
    def rebases_left(self):
        return max(self.rebases - self._taken, 0)


def probed(mesh, **kwargs):
    return MicroscaleStress(mesh, ProbedNeoHookean(gauss_points(mesh).count, **kwargs))


def test_a_numpy_model_plugged_in_gives_its_ufl_twins_newton_path_and_answer():
    u_twin, steps_twin, twin = demo.solve(lambda mesh: NeoHookean(G=G, nu=NU))
    # the twin's Cauchy stress at the Gauss points, from UFL's derivative of its energy
    F = twin.F
    P = ufl.diff(sum(twin.material.energy_parts(twin.H)), twin.H)
    points = gauss_points(twin.domain)
    sigma_twin = fem.Expression(P * F.T / ufl.det(F), points.reference).eval(twin.domain, points.cells)
    twin.destroy()
    u, steps, problem = demo.solve(probed)
    material = problem.material
    assert isinstance(material, QuadraturePointMaterial) and isinstance(material.model, MicroscaleModel)
    assert demo.norm(u_twin) > 1e-2  # a finite deformation (µm), not a linear one
    assert demo.norm(u - u_twin) <= 1e-10 * demo.norm(u_twin)  # measured: 2.6e-16
    assert [s.iterations for s in steps] == [s.iterations for s in steps_twin]  # the same tangent
    assert material.model.calls["commit"] == len(steps) and material.model.calls["rebase"] == 0
    sigma = material.cauchy_gauss().reshape(sigma_twin.shape)
    scale = np.sqrt(MPI.COMM_WORLD.allreduce(float(np.max(sigma_twin**2)), op=MPI.MAX))
    assert MPI.COMM_WORLD.allreduce(float(np.abs(sigma - sigma_twin).max()), op=MPI.MAX) <= 1e-8 * scale
    summary = material.solver_summary()
    assert summary["microscale_evaluations"] == material.model.calls["evaluate"] > len(steps)
    problem.destroy()


def test_the_plugin_demo_runs_and_agrees_with_its_twin(capsys):
    assert demo.main() == 0
    if MPI.COMM_WORLD.rank == 0:
        assert "relative difference" in capsys.readouterr().out


def test_a_model_asking_for_a_rebase_gets_one_per_load_step_after_its_first_moved_evaluation():
    _, steps, problem = demo.solve(lambda mesh: probed(mesh, rebases=1))
    calls = problem.material.model.calls
    # step 1 starts at u = 0 (F = I everywhere: nothing moved, no rebase); each step rebases once
    assert calls["rebase"] == len(steps) == calls["commit"]
    problem.destroy()


@pytest.mark.parametrize("reported", [True, False])
def test_a_point_failing_on_one_rank_rejects_the_iterate_on_every_rank(reported, caplog):
    """Reported or not (a NaN the model did not list), a failed point on rank 0 rejects
    the iterate everywhere: cut back, failed again, stopped, on every rank."""
    with pytest.raises(ConvergenceError) as err:
        demo.solve(lambda mesh: probed(mesh, fail_at=3, fail_after=2, reports_failure=reported), steps=1)
    assert err.value.last_converged_load == 0.0
    if MPI.COMM_WORLD.rank == 0:
        rejected = [r.getMessage() for r in caplog.records if "macro iterate rejected" in r.getMessage()]
        assert rejected and all("1 point(s) of ProbedNeoHookean failed" in m for m in rejected)


def test_a_model_of_the_wrong_size_or_kind_is_refused():
    mesh = demo.small_gel().mesh
    count = gauss_points(mesh).count
    assert count == 8 * mesh.topology.index_map(3).size_local
    with pytest.raises(ValueError, match=f"model.points must be {count}"):
        MicroscaleStress(mesh, demo.NumpyNeoHookean(count + 1))
    with pytest.raises(TypeError, match="MicroscaleModel"):
        MicroscaleStress(mesh, NeoHookean())


def test_a_model_answering_in_the_wrong_shape_is_named():
    class Flat(demo.NumpyNeoHookean):
        def evaluate(self, F):
            tau, dtau, report = super().evaluate(F)
            return tau, dtau.reshape(len(F), 9, 9), report

    gel = demo.small_gel()
    material = MicroscaleStress(gel.mesh, Flat(gauss_points(gel.mesh).count))
    problem = HyperelasticProblem(gel.mesh, material, *gel_traction(gel, 0.5))
    with pytest.raises(ValueError, match=r"Flat.evaluate returned dτ/dF of shape \(\d+, 9, 9\), expected"):
        material.update()
    problem.destroy()


def test_gauss_point_keys_do_not_depend_on_the_partition():
    """Each point's key (original cell × 8 + point) and position are the same on 1 and on
    all ranks: what a plug-in model's per-point data can be keyed by."""
    keys, where = {}, {}
    for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
        mesh = demo.small_gel(comm).mesh
        points = gauss_points(mesh)
        x = points.positions
        # the 2×2×2 points are symmetric about each cell's centre: the mean of the 8 is the
        # mean of the cell's 8 nodes (each trilinear shape function averages 1/8 over them)
        nodes = mesh.geometry.x[mesh.geometry.dofmaps[0][points.cells]]
        assert np.allclose(x.reshape(-1, 8, 3).mean(axis=1), nodes.mean(axis=1), rtol=0, atol=1e-12)
        gathered = MPI.COMM_WORLD.allgather((points.keys, x)) if comm is MPI.COMM_WORLD else [(points.keys, x)]
        keys[comm.size] = np.concatenate([k for k, _ in gathered])
        where[comm.size] = np.concatenate([p for _, p in gathered])
    serial, parallel = keys[1], keys[MPI.COMM_WORLD.size]
    assert len(np.unique(serial)) == len(serial) and np.array_equal(np.sort(serial), np.sort(parallel))
    order_s, order_p = np.argsort(serial), np.argsort(parallel)
    assert np.allclose(where[1][order_s], where[MPI.COMM_WORLD.size][order_p], atol=1e-12)


class WithBoundaryTerm(demo.NumpyNeoHookean):
    """The demo's model whose reports carry a boundary term J Q = c (F₀₀ − 1), or ``shape``
    for a model that answers one of the wrong shape."""

    c = np.array([0.3, -0.2, 0.1])  # kPa/µm
    boundary_term = True  # its reports carry one (BoundaryTermModel)

    def __init__(self, points, shape=None):
        super().__init__(points)
        self.shape = shape

    def evaluate(self, F):
        tau, dtau, report = super().evaluate(F)
        q = self.c[None, :] * (F[:, 0, 0] - 1.0)[:, None]
        dq = np.zeros((len(F), 3, 3, 3))
        dq[:, :, 0, 0] = self.c
        report.boundary_term = (q.reshape(self.shape) if self.shape else q, dq)
        return tau, dtau, report


def test_a_plugin_boundary_term_enters_the_residual_and_jacobian_as_its_ufl_twin():
    gel = demo.small_gel()
    count = gauss_points(gel.mesh).count
    problems = [HyperelasticProblem(gel.mesh, MicroscaleStress(gel.mesh, WithBoundaryTerm(count), boundary_term=term),
                                    *gel_traction(gel, 0.5)) for term in (False, True)]
    for p in problems:
        p.u.interpolate(lambda X: np.vstack([0.01 * X[1] + 1e-3 * X[0] * X[1], 2e-3 * X[0], 0 * X[0]]))
    residual, jacobian, size = term_against_twin(
        *problems, lambda u, v: ufl.inner(ufl.as_vector(WithBoundaryTerm.c) * ufl.grad(u)[0, 0], v))
    assert size > 0 and residual <= 1e-13 and jacobian <= 1e-13
    for p in problems:
        p.destroy()


def test_a_plugin_boundary_term_of_the_wrong_shape_is_named():
    from fenicsfiber.errors import PluginError

    gel = demo.small_gel()
    material = MicroscaleStress(gel.mesh, WithBoundaryTerm(gauss_points(gel.mesh).count, shape=(-1,)),
                                boundary_term=True)
    problem = HyperelasticProblem(gel.mesh, material, *gel_traction(gel, 0.5))
    with pytest.raises(PluginError, match=r"report.boundary_term's J Q of shape \(\d+,\), expected \(\d+, 3\)"):
        material.update()
    problem.destroy()


def test_a_plugin_that_returns_a_boundary_term_without_saying_so_is_named():
    from fenicsfiber.errors import PluginError

    class Undeclared(WithBoundaryTerm):
        boundary_term = False

    gel = demo.small_gel()
    material = MicroscaleStress(gel.mesh, Undeclared(gauss_points(gel.mesh).count), boundary_term=True)
    problem = HyperelasticProblem(gel.mesh, material, *gel_traction(gel, 0.5))
    problem.u.interpolate(lambda X: np.vstack([1e-3 * X[0], 0 * X[0], 0 * X[0]]))
    with pytest.raises(PluginError, match="does not say it supplies one"):
        material.update()
    problem.destroy()
