"""A residual that is resolved only to a noise floor (HyperelasticProblem's stall test).

Floppy growth networks give a stress that is not a smooth function of F: a nearby F may
end one Newton step more or less, one minimum away.  The stand-in here is a neo-Hookean
stress supplied at the Gauss points (a QuadraturePointMaterial written in the test: the
protocol is all a plug-in needs) plus a deterministic noise δ·‖P‖·sin(1e9·F), which no
Newton step can follow, and the exact tangent of the smooth part."""

import basix
import basix.ufl
import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI

from fenicsfiber.errors import ConvergenceError
from fenicsfiber.materials.lifecycle import QuadraturePointBase
from fenicsfiber.materials import NeoHookean
from fenicsfiber.mesh import GelGeometry, build_gel_mesh
from fenicsfiber.problem import HyperelasticProblem, solve_load_path
from fenicsfiber.problem.distortion import VolumeChange
from fenicsfiber.problem.hyperelastic import FULL_DEGREE
from fenicsfiber.problem.loads import gel_traction
from fenicsfiber.problem.protocols import QuadraturePointMaterial

LAW = NeoHookean(G=1.0, nu=0.3)  # kPa; ν far from locking: the whole energy at the 8 points


class NoisyGaussPointStress(QuadraturePointBase):
    """P(F) = ∂W/∂F + δ‖∂W/∂F‖ sin(1e9 F) at the 2×2×2 Gauss points, dP/dF of W only."""

    def __init__(self, domain, noise: float):
        self.domain, self.noise = domain, noise
        self.points, _ = basix.make_quadrature(basix.CellType.hexahedron, FULL_DEGREE)
        self.cells = np.arange(domain.topology.index_map(3).size_local, dtype=np.int32)
        cell = domain.basix_cell()
        space = lambda shape: fem.functionspace(  # noqa: E731
            domain, basix.ufl.quadrature_element(cell, value_shape=shape, degree=FULL_DEGREE))
        self._P, self._dP = fem.Function(space((3, 3))), fem.Function(space((3, 3, 3, 3)))
        self._slots = self._P.function_space.dofmap.list[self.cells].ravel()  # owned cells' points

    def forms(self, u, v, du):
        H = ufl.variable(ufl.grad(u))
        P = ufl.diff(sum(LAW.energy_parts(H)), H)
        self._F, self._P_smooth = (fem.Expression(e, self.points) for e in (ufl.Identity(3) + H, P))
        self._dP_smooth = fem.Expression(ufl.diff(P, H), self.points)
        dx = ufl.Measure("dx", domain=self.domain, metadata={"quadrature_degree": FULL_DEGREE})
        i, j, k, l = ufl.indices(4)
        tangent = ufl.as_tensor(self._dP[i, j, k, l] * ufl.grad(du)[k, l], (i, j))
        return ufl.inner(self._P, ufl.grad(v)) * dx, ufl.inner(tangent, ufl.grad(v)) * dx

    def update(self) -> bool:
        F = self._F.eval(self.domain, self.cells).reshape(-1, 9)
        P = self._P_smooth.eval(self.domain, self.cells).reshape(-1, 9)
        size = np.linalg.norm(P, axis=1, keepdims=True)
        self._P.x.array.reshape(-1, 9)[self._slots] = P + self.noise * size * np.sin(1e9 * F)
        self._dP.x.array.reshape(-1, 81)[self._slots] = self._dP_smooth.eval(self.domain, self.cells).reshape(-1, 81)
        return True

    def stability_tangent(self, on):
        pass

    def cauchy_gauss(self):
        raise NotImplementedError

    def commit(self):
        pass

    def rollback(self):
        pass

    def solver_summary(self):
        return {}


class TighteningNoisyStress(NoisyGaussPointStress):
    """The same, with noise ÷ 100 once tightened (its ``tighten``)."""

    def __init__(self, domain, noise: float):
        super().__init__(domain, noise)
        self.scene_noise, self.calls = noise, []

    def tighten(self) -> bool:
        self.calls.append("tighten")
        if self.noise != self.scene_noise:
            return False
        self.noise = 1e-2 * self.scene_noise
        return True

    def relax(self) -> None:
        self.calls.append("relax")
        self.noise = self.scene_noise


def solve(noise, snes_rtol, max_iterations=25, material_type=None):
    gel = build_gel_mesh(GelGeometry(thickness=6.0, length=30.0, refined_length=18.0, fine_size=1.5,
                                     coarse_size=6.0))
    material = (material_type or NoisyGaussPointStress)(gel.mesh, noise)
    assert isinstance(material, QuadraturePointMaterial)
    problem = HyperelasticProblem(gel.mesh, material, *gel_traction(gel, 6.0),
                                  {"petsc_options": {"snes_rtol": snes_rtol, "snes_max_it": max_iterations}})
    try:
        history = solve_load_path(problem, steps=2, max_cutbacks=1)
        owned = problem.V.dofmap.index_map.size_local * 3
        if material_type is not None:
            return problem.u.x.array[:owned].copy(), history, material
        return problem.u.x.array[:owned].copy(), history
    finally:
        problem.destroy()


def norm(values):
    return np.sqrt(MPI.COMM_WORLD.allreduce(float(np.sum(values**2)), op=MPI.SUM))


@pytest.fixture(scope="module")
def smooth():
    u, history = solve(0.0, 1e-10)
    assert not any(r.noise_limited for r in history)  # a smooth residual meets its tolerance
    return u


def test_noise_limited_solve_is_accepted_on_its_step_and_is_as_accurate_as_asked(smooth):
    """With noise 1e-6 the residual stalls above 1e-6 of the load: accepted on the step
    size, and u is within 1e-6·‖u‖ of the noise-free solution (measured: 4.0e-7; the
    residual stalled at 3e-6 of the load scale, steps of 5e-7 of ‖u‖)."""
    u, history = solve(1e-6, 1e-6)
    assert any(r.noise_limited for r in history)
    assert norm(u - smooth) <= 1e-6 * norm(smooth)


def test_a_tolerance_below_the_noise_stops_and_says_the_residual_stagnated():
    with pytest.raises(ConvergenceError, match="the residual stagnated at .* not resolved that far"):
        solve(1e-6, 1e-10, max_iterations=8)  # it stagnates from the 3rd iteration on


def test_a_stall_next_to_crushed_elements_is_not_blamed_on_the_stress(monkeypatch):
    """The same stall with every state reported crushed (det F 0.1 < CRUSHED_J): Newton is
    at the end of a stable branch, not at the stress's noise, so the message does not say
    the stress is not resolved far enough and the material is not tightened."""
    monkeypatch.setattr(VolumeChange, "worst", lambda self: (0.1, "min det F = 0.1 in the cell centred at (0, 0, 0) µm"))
    with pytest.raises(ConvergenceError, match="the residual stagnated at") as err:
        solve(1e-6, 1e-10, max_iterations=8, material_type=TighteningNoisyStress)
    message = str(err.value)
    assert "not resolved that far" not in message and "tightened" not in message
    assert "elements crushed below" in message


def test_a_step_that_stalls_on_the_noise_is_retried_with_the_material_tightened(smooth):
    """The case above with a material that can resolve its stress 100× better: each load
    step fails once at the scene's noise, converges on the same increment tightened
    (no cut-back), and the material is relaxed again for the next step; the answer is
    as accurate as the tightened noise allows (measured: 3.2e-9)."""
    with pytest.raises(ConvergenceError, match="stagnated"):
        solve(1e-6, 1e-8, max_iterations=8)  # without: stalled on the scene's noise, cut back, stopped
    u, history, material = solve(1e-6, 1e-8, max_iterations=8, material_type=TighteningNoisyStress)
    assert [r.load_factor for r in history] == [0.5, 1.0]  # the nominal increments: no cut-back
    assert all(r.tightened and r.cutbacks == 0 for r in history)
    assert material.calls == ["tighten", "relax"] * 2 and material.noise == 1e-6
    assert norm(u - smooth) <= 1e-8 * norm(smooth)


def test_a_noise_floor_of_a_few_percent_of_the_load_is_still_accepted_on_its_step(smooth):
    """Noise 5e-3: the residual stalls at 1.6–1.8e-2 of the load scale (measured; above the
    former stall bound of 1e-2, which growth's library seed 2017 exceeded at h = 10 µm with
    1.3–1.8e-2), with Newton steps of 2.4–2.9e-3 of ‖u‖, below snes_rtol·‖u‖: accepted on
    the step, and u as accurate as snes_rtol asks."""
    u, history = solve(5e-3, 5e-3)
    assert any(r.noise_limited for r in history)
    assert norm(u - smooth) <= 5e-3 * norm(smooth)
