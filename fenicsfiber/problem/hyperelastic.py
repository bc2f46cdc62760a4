"""Quasi-static hyperelasticity on P1 hexahedra, solved with PETSc SNES (units µm, nN, kPa).

The residual is R(u) = ∫ P(F) : ∇v dx − λ f_ext, with f_ext the nodal point loads at
full load and λ the load factor.  With ``volumetric_integration = "reduced"`` the
material's volumetric energy is integrated with one Gauss point per hexahedron
(selectively reduced integration, as Abaqus C3D8), the rest with 2×2×2 points.

FFCx 0.11 can miscompile one form holding two cell integrals of different degree on
the same subdomain, so the reduced integral lives on its own subdomain tag (1)
while the fully integrated part uses the default "everywhere" domain; the tests
check the assembled residual and Jacobian against the parts assembled apart.
"""

from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem, mesh as dmesh
from dolfinx.fem import petsc as fem_petsc
from petsc4py import PETSc

from fenicsfiber.validation import require_choice

#: Quadrature degree of the full 2×2×2 Gauss rule on hexahedra (basix).
FULL_DEGREE = 2
REDUCED_TAG = 1


def default_parameters() -> dict:
    """Solver parameters; ``petsc_options`` are set under ``petsc_options_prefix``."""
    return {
        "volumetric_integration": "reduced",
        "petsc_options_prefix": "fenicsfiber_",
        "petsc_options": {
            "snes_type": "newtonls",
            "snes_linesearch_type": "none",
            "snes_rtol": 1e-10,
            "snes_atol": 1e-10,
            "snes_stol": 0.0,
            "snes_max_it": 25,
            "ksp_type": "preonly",
            "pc_type": "lu",
            "pc_factor_mat_solver_type": "mumps",
        },
    }


class HyperelasticProblem:
    """One displacement field u (µm) on a hexahedral mesh with a continuum material.

    ``dirichlet`` is a callable (V, load_factor_constant) -> list of DirichletBC, whose
    values may depend on the load factor through functions it updates in ``update``.
    ``point_loads`` is a callable V -> list of (dof_indices, values) at full load, with
    local owned dofs of the blocked vector and values in nN.
    """

    def __init__(self, domain, material, dirichlet, point_loads=None, parameters=None):
        params = default_parameters()
        params.update({k: v for k, v in (parameters or {}).items() if k != "petsc_options"})
        params["petsc_options"] = {**params["petsc_options"], **(parameters or {}).get("petsc_options", {})}
        self.parameters = params
        require_choice("solver.volumetric_integration", params["volumetric_integration"], {"full", "reduced"})

        self.domain = domain
        self.material = material
        self.V = fem.functionspace(domain, ("Lagrange", 1, (domain.geometry.dim,)))
        self.u = fem.Function(self.V, name="displacement")
        self.load_factor = 0.0
        self.bcs, self._update_bcs = dirichlet(self.V)

        v, du = ufl.TestFunction(self.V), ufl.TrialFunction(self.V)
        self.F = ufl.variable(ufl.Identity(3) + ufl.grad(self.u))
        if hasattr(material, "forms"):  # stress supplied at quadrature points (networks)
            residual, jacobian = material.forms(self.u, v, du)
            self.residual_form, self.jacobian_form = fem.form(residual), fem.form(jacobian)
            self.energy_full = self.energy_reduced = None
            self._finish_setup(point_loads)
            return
        if hasattr(material, "first_piola"):  # a UFL stress without an energy
            residual = ufl.inner(material.first_piola(self.F), ufl.grad(v)) * ufl.dx(
                metadata={"quadrature_degree": FULL_DEGREE})
            self.residual_form = fem.form(residual)
            self.jacobian_form = fem.form(ufl.derivative(residual, self.u, du))
            self.energy_full = self.energy_reduced = None
            self._finish_setup(point_loads)
            return
        W_full, W_reduced = material.energy_parts(self.F)
        dx_full = ufl.Measure("dx", domain=domain, metadata={"quadrature_degree": FULL_DEGREE})
        if params["volumetric_integration"] == "reduced":
            tdim = domain.topology.dim
            owned = np.arange(domain.topology.index_map(tdim).size_local, dtype=np.int32)
            tags = dmesh.meshtags(domain, tdim, owned, np.full_like(owned, REDUCED_TAG))
            dx_reduced = ufl.Measure(
                "dx", domain=domain, subdomain_data=tags, subdomain_id=REDUCED_TAG,
                metadata={"quadrature_degree": 1},
            )
        else:
            dx_reduced = dx_full
        self.energy_full, self.energy_reduced = W_full, W_reduced
        potential = W_full * dx_full + W_reduced * dx_reduced
        residual = ufl.derivative(potential, self.u, v)
        self.residual_form = fem.form(residual)
        self.jacobian_form = fem.form(ufl.derivative(residual, self.u, du))
        self._finish_setup(point_loads)

    def _finish_setup(self, point_loads):
        self._f_ext = fem_petsc.create_vector(self.V)
        with self._f_ext.localForm() as f:
            f.set(0.0)
        for dofs, values in (point_loads(self.V) if point_loads else []):
            self._f_ext.array[dofs] += values
        self._b = fem_petsc.create_vector(self.V)
        self._x = fem_petsc.create_vector(self.V)
        self._A = fem_petsc.create_matrix(self.jacobian_form)
        self._snes = self._create_snes()

    # --- SNES --------------------------------------------------------------
    def _create_snes(self):
        prefix = self.parameters["petsc_options_prefix"]
        opts = PETSc.Options()
        for key, value in self.parameters["petsc_options"].items():
            opts[f"{prefix}{key}"] = value
        snes = PETSc.SNES().create(self.domain.comm)
        snes.setOptionsPrefix(prefix)
        snes.setFunction(self._assemble_residual, self._b)
        snes.setJacobian(self._assemble_jacobian, self._A)
        snes.setFromOptions()
        return snes

    def _set_state(self, x):
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        x.copy(self.u.x.petsc_vec)
        self.u.x.scatter_forward()

    def _assemble_residual(self, snes, x, b):
        self._set_state(x)
        with b.localForm() as b_local:
            b_local.set(0.0)
        if hasattr(self.material, "update") and not self.material.update():
            b.set(np.nan)  # a network failed: SNES stops with DIVERGED_FUNCTION_NANORINF, the step is cut
            return
        fem_petsc.assemble_vector(b, self.residual_form)
        fem_petsc.apply_lifting(b, [self.jacobian_form], [self.bcs], x0=[x], alpha=-1.0)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        b.axpy(-self.load_factor, self._f_ext)
        fem_petsc.set_bc(b, self.bcs, x, -1.0)

    def _assemble_jacobian(self, snes, x, A, P):
        A.zeroEntries()
        fem_petsc.assemble_matrix(A, self.jacobian_form, bcs=self.bcs)
        A.assemble()

    # --- public ------------------------------------------------------------
    def set_load(self, load_factor: float) -> None:
        """Set the load factor λ ∈ [0, 1] of point loads and prescribed displacements."""
        self.load_factor = float(load_factor)
        self._update_bcs(self.load_factor)

    def commit(self) -> None:
        """Accept the current state (microscale states of a quadrature-point material)."""
        if hasattr(self.material, "commit"):
            self.material.commit()

    def rollback(self) -> None:
        if hasattr(self.material, "rollback"):
            self.material.rollback()

    def solve(self) -> tuple[bool, int, float]:
        """One Newton solve at the current load: (converged, iterations, final residual norm).

        A diverged or non-finite solve returns converged = False; the caller restores state.
        """
        self.u.x.petsc_vec.copy(self._x)
        self._snes.solve(None, self._x)
        reason = self._snes.getConvergedReason()
        norm = self._snes.getFunctionNorm()
        if reason == PETSc.SNES.ConvergedReason.DIVERGED_FUNCTION_NANORINF:
            norm = float("nan")  # SNES keeps the last finite norm (0 before the first)
        finite = bool(np.isfinite(norm)) and bool(np.isfinite(self._x.norm()))
        self._set_state(self._x)
        return (reason > 0 and finite), self._snes.getIterationNumber(), float(norm)

    def internal_force(self) -> PETSc.Vec:
        """Assembled internal nodal force ∫ P : ∇v dx at the current u (nN), no BCs applied."""
        if hasattr(self.material, "update") and not self.material.update():
            raise RuntimeError("the quadrature-point material failed at the current state")
        b = fem_petsc.create_vector(self.V)
        with b.localForm() as b_local:
            b_local.set(0.0)
        fem_petsc.assemble_vector(b, self.residual_form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return b

    def cauchy_stress_parts(self):
        """UFL Cauchy stress of the fully integrated and of the reduced energy part (kPa)."""
        J = ufl.det(self.F)
        return tuple(ufl.diff(W, self.F) * self.F.T / J for W in (self.energy_full, self.energy_reduced))

    def destroy(self):
        for obj in (self._snes, self._A, self._b, self._x, self._f_ext):
            obj.destroy()
