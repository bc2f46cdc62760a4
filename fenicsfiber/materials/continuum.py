"""Continuum hyperelastic strain energies in UFL (stress unit kPa = nN/µm²).

Each material splits its energy into a part integrated with the full 2×2×2 rule
and a volumetric part that selectively reduced integration evaluates with one
point per hexahedron (as Abaqus C3D8 does), see ``problem.hyperelastic``.
"""

from __future__ import annotations

import dataclasses

import ufl

from fenicsfiber.errors import SceneError
from fenicsfiber.validation import require_non_negative, require_poisson, require_positive


@dataclasses.dataclass(frozen=True)
class Yeoh:
    """Abaqus third-order reduced polynomial (Yeoh), MODEL.md §2.

    W = Σ_i C_i0 (Ī1 − 3)^i + (J − 1)² / D1, with D1 = 2 / K0 from ν and μ0 = 2 C10.
    Defaults are the paper's Table 1 (130, 120, 125 Pa; ν = 0.49), in kPa.
    """

    C10: float = 0.130
    C20: float = 0.120
    C30: float = 0.125
    nu: float = 0.49

    def __post_init__(self):
        require_positive("material.C10", self.C10)
        require_non_negative("material.C20", self.C20)
        require_non_negative("material.C30", self.C30)
        require_poisson("material.nu", self.nu)

    @property
    def initial_shear_modulus(self) -> float:
        return 2.0 * self.C10

    @property
    def bulk_modulus(self) -> float:
        mu0 = self.initial_shear_modulus
        return 2.0 * mu0 * (1.0 + self.nu) / (3.0 * (1.0 - 2.0 * self.nu))

    @property
    def D1(self) -> float:
        return 2.0 / self.bulk_modulus

    def shear_stress(self, gamma):
        """Analytic simple-shear stress τ(γ) (kPa), J = 1 and Ī1 = 3 + γ²."""
        return 2.0 * gamma * (self.C10 + 2.0 * self.C20 * gamma**2 + 3.0 * self.C30 * gamma**4)

    def energy_parts(self, F):
        J = ufl.det(F)
        I1_bar = J ** (-2.0 / 3.0) * ufl.tr(F.T * F)
        s = I1_bar - 3.0
        deviatoric = self.C10 * s + self.C20 * s**2 + self.C30 * s**3
        volumetric = (J - 1.0) ** 2 / self.D1
        return deviatoric, volumetric


@dataclasses.dataclass(frozen=True)
class NeoHookean:
    """Compressible neo-Hookean, the fiber model's matrix term (MODEL.md §3).

    W = G/2 (I1 − 3 − 2 ln J) + λ/2 (ln J)², λ = 2Gν/(1 − 2ν), whose Cauchy stress is
    σ = (G/J)(B − I) + (2Gν/(J(1 − 2ν))) ln J I.  Default G = 10 Pa, ν = 0.49 (kPa).
    """

    G: float = 0.010
    nu: float = 0.49

    def __post_init__(self):
        require_positive("material.G", self.G)
        require_poisson("material.nu", self.nu)

    @property
    def lame_lambda(self) -> float:
        return 2.0 * self.G * self.nu / (1.0 - 2.0 * self.nu)

    def shear_stress(self, gamma):
        """Analytic simple-shear stress τ(γ) = G γ (kPa)."""
        return self.G * gamma

    def energy_parts(self, F):
        J = ufl.det(F)
        lnJ = ufl.ln(J)
        deviatoric = 0.5 * self.G * (ufl.tr(F.T * F) - 3.0 - 2.0 * lnJ)
        volumetric = 0.5 * self.lame_lambda * lnJ**2
        return deviatoric, volumetric


CONTINUUM_MATERIALS = {"yeoh": Yeoh, "neo_hookean": NeoHookean}


def continuum_material(kind: str, **parameters):
    """A continuum material from its scene name and parameters (kPa)."""
    if kind not in CONTINUUM_MATERIALS:
        raise SceneError(f"material.type must be one of {sorted(CONTINUUM_MATERIALS)}, got {kind!r}")
    cls = CONTINUUM_MATERIALS[kind]
    allowed = {f.name for f in dataclasses.fields(cls)}
    unknown = set(parameters) - allowed
    if unknown:
        raise SceneError(
            f"material: unknown key(s) {sorted(unknown)} for type {kind!r}; allowed: {sorted(allowed)}"
        )
    return cls(**parameters)
