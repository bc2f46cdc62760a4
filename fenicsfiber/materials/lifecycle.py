"""One lifecycle for every kind of material (``problem.protocols.MaterialLifecycle``).

HyperelasticProblem drives every material alike: it asks for the forms of the stress
not given by a UFL energy, the energy it integrates itself, and calls update, commit,
rollback, tighten and the rest at the same points of every solve.  A quadrature-point
material (``coupling.MicroscaleStress``, ``NetworkStress``) implements that itself; a
UFL energy or a UFL stress gets it here, with nothing to update, commit or tighten.
This is the one place where the kind of a material is looked at.
"""

from __future__ import annotations

import ufl

from fenicsfiber.errors import SceneError
from fenicsfiber.problem.protocols import MaterialLifecycle, StrainEnergy, UFLStress


class _Stateless:
    """The lifecycle of a stress that is a UFL function of u: nothing to do."""

    supplied_at_points = False
    energy = None

    def supplied_forms(self, u, v, du, F, dx_full, volumetric_integration):
        return None, None

    def update(self) -> bool:
        return True

    def commit(self) -> None:
        pass

    def rollback(self) -> None:
        pass

    def tighten(self) -> bool:
        return False

    def relax(self) -> None:
        pass

    def linearised_last(self) -> bool:
        return False

    def set_exact(self, exact: bool) -> None:
        pass

    def stability_tangent(self, on: bool) -> None:
        pass


class EnergyLifecycle(_Stateless):
    """A UFL strain energy: the problem integrates it (the volumetric part with the scene's rule)."""

    def __init__(self, energy: StrainEnergy):
        self.energy = energy


class StressLifecycle(_Stateless):
    """A UFL first Piola–Kirchhoff stress of F, integrated with the full rule only."""

    def __init__(self, stress: UFLStress):
        self.stress = stress

    def supplied_forms(self, u, v, du, F, dx_full, volumetric_integration):
        if volumetric_integration != "full":
            raise SceneError("solver.volumetric_integration must be 'full' for a stress without an "
                             "energy split (no volumetric part to integrate apart)")
        return ufl.inner(self.stress.first_piola(F), ufl.grad(v)) * dx_full, None


class QuadraturePointBase(_Stateless):
    """The lifecycle of a quadrature-point material (``QuadraturePointMaterial``): its
    ``forms`` are the supplied ones, its ``matrix`` the energy the problem integrates;
    nothing to tighten or linearise unless a subclass says so.  Subclasses implement
    ``forms``, ``update``, ``commit``, ``rollback`` (and the rest of the protocol)."""

    supplied_at_points = True
    matrix = None

    @property
    def energy(self):
        return self.matrix

    def supplied_forms(self, u, v, du, F, dx_full, volumetric_integration):
        return self.forms(u, v, du)


def lifecycle_of(material) -> MaterialLifecycle:
    """The lifecycle HyperelasticProblem drives ``material`` by: the material itself where
    it has one (a quadrature-point material), else that of a UFL energy or stress."""
    if isinstance(material, MaterialLifecycle):
        return material
    if isinstance(material, StrainEnergy):
        return EnergyLifecycle(material)
    if isinstance(material, UFLStress):
        return StressLifecycle(material)
    raise TypeError(f"{type(material).__name__} implements none of StrainEnergy, UFLStress, "
                    "MaterialLifecycle (fenicsfiber.problem.protocols; a quadrature-point material "
                    "subclasses fenicsfiber.materials.lifecycle.QuadraturePointBase)")
