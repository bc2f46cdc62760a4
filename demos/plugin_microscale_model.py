"""Plugging a microscale model of your own into the gel (units: µm, nN, kPa).

A microscale model is plain numpy: at each Gauss point it turns the deformation
gradient F into the Kirchhoff stress τ = Jσ and its tangent dτ/dF, and keeps (or, like
this one, has no) state that only ``commit`` makes permanent
(``fenicsfiber.problem.protocols.MicroscaleModel``).  ``MicroscaleStress`` puts it at the
Gauss points of the macro problem; nothing else is needed.

The model here is a compressible neo-Hookean law, so that the answer can be checked: the
same law as the package's UFL ``NeoHookean``, integrated by the same 2×2×2 rule, must give
the same Newton path and displacement.  Swap in your own law (a fiber network, a
constitutive model calibrated on your gel) and keep the rest.

    .venv/bin/python demos/plugin_microscale_model.py        (or under mpirun)

A scene names the plug-in by this file and ``neo_hookean``, the callable that builds the
model at a rank's Gauss points (demos/plugin_traction.toml):

    .venv/bin/python -m fenicsfiber run demos/plugin_traction.toml
"""

# mpi4py before dolfinx/petsc4py, or libmpi is not found
from mpi4py import MPI

import numpy as np

from fenicsfiber.coupling import GaussPoints, gauss_points, plug_in
from fenicsfiber.materials import NeoHookean
from fenicsfiber.materials.microscale import MicroscaleModelBase, PointReport
from fenicsfiber.mesh import GelGeometry, build_gel_mesh
from fenicsfiber.problem import HyperelasticProblem, solve_load_path
from fenicsfiber.problem.loads import gel_traction

G, NU = 0.01, 0.3  # kPa and Poisson ratio (far from locking: full integration suits both)


class NumpyNeoHookean(MicroscaleModelBase):
    """τ = G(F Fᵀ − I) + λ ln J I, from W = G/2 (I₁ − 3 − 2 ln J) + λ/2 (ln J)², with
    dτ_ij/dF_kl = G(δ_ik F_jl + F_il δ_jk) + λ F⁻¹_lk δ_ij, at ``points`` Gauss points.

    Its only state is the committed F, which ``iterations`` in the report compares with:
    1 where F moved from it (the work a stateful model would do there), 0 elsewhere.
    ``rollback`` and ``rebase`` have nothing to do (``MicroscaleModelBase``);
    ``committed_fields`` and ``restore_fields`` (a ``RestartableModel``) let checkpoints
    save and restore it."""

    def __init__(self, points: int, G: float = G, nu: float = NU):
        super().__init__(points)
        self.G, self.lame = G, 2.0 * G * nu / (1.0 - 2.0 * nu)
        self._committed_F = np.tile(np.eye(3), (points, 1, 1))
        self._last_F = self._committed_F

    def evaluate(self, F):
        I = np.eye(3)
        J = np.linalg.det(F)
        tau = self.G * (F @ np.swapaxes(F, 1, 2) - I) + self.lame * np.log(J)[:, None, None] * I
        dtau = (self.G * (np.einsum("ik,njl->nijkl", I, F) + np.einsum("nil,jk->nijkl", F, I))
                + self.lame * np.einsum("nlk,ij->nijkl", np.linalg.inv(F), I))
        moved = np.any((F != self._committed_F).reshape(len(F), 9), axis=1).astype(np.int64)
        self._last_F = F.copy()
        return tau, dtau, PointReport(moved)

    def commit(self):
        self._committed_F = self._last_F

    def committed_fields(self):
        return {"F": (np.full(self.points, 9), self._committed_F.reshape(-1).copy())}

    def restore_fields(self, fields):
        self._committed_F = self._last_F = np.asarray(fields["F"][1], float).reshape(self.points, 3, 3)


def neo_hookean(points: GaussPoints, G: float = G, nu: float = NU) -> NumpyNeoHookean:
    """The model at this rank's Gauss points: what a scene's ``microscale.model`` names."""
    return NumpyNeoHookean(points.count, G, nu)


def small_gel(comm=MPI.COMM_WORLD):
    """A 4 µm gel, 20 µm long, FA from 6 to 10 µm (seconds to solve)."""
    return build_gel_mesh(GelGeometry(thickness=4.0, length=20.0, refined_length=16.0, fa_start=6.0,
                                      fa_end=10.0, fine_size=2.0, coarse_size=4.0, refined_depth=2.0), comm)


def solve(material_of, force=0.5, steps=2, snes_rtol=1e-10):
    """(owned displacement dofs, load steps, problem) of the small gel pulled at its FA
    by ``force`` nN, with the material ``material_of(mesh)``."""
    gel = small_gel()
    problem = HyperelasticProblem(gel.mesh, material_of(gel.mesh), *gel_traction(gel, force),
                                  {"volumetric_integration": "full", "petsc_options": {"snes_rtol": snes_rtol}})
    history = solve_load_path(problem, steps=steps, max_cutbacks=1)
    owned = problem.V.dofmap.index_map.size_local * 3
    return problem.u.x.array[:owned].copy(), history, problem


def plugged(mesh):
    """The plug-in: this rank's Gauss points, the model at them, the material."""
    return plug_in(mesh, neo_hookean(gauss_points(mesh)))


def norm(values):
    return np.sqrt(MPI.COMM_WORLD.allreduce(float(np.sum(values**2)), op=MPI.SUM))


def main() -> int:
    rows = {}
    for name, material_of in (("numpy model at the Gauss points", plugged),
                              ("UFL NeoHookean", lambda mesh: NeoHookean(G=G, nu=NU))):
        u, history, problem = solve(material_of)
        rows[name] = (u, [r.iterations for r in history])
        problem.destroy()
    (u_plug, it_plug), (u_ufl, it_ufl) = rows.values()
    difference = norm(u_plug - u_ufl) / norm(u_ufl)
    sizes = {name: norm(u) for name, (u, _) in rows.items()}  # collective: on every rank
    if MPI.COMM_WORLD.rank == 0:
        for name, (_, iterations) in rows.items():
            print(f"{name:32s} |u| = {sizes[name]:.12f} µm (all dofs)  Newton iterations per step {iterations}")
        print(f"relative difference {difference:.1e}")
    return 0 if difference <= 1e-10 and it_plug == it_ufl else 1


if __name__ == "__main__":
    raise SystemExit(main())
