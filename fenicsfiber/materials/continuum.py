"""Continuum hyperelastic strain energies in UFL (stress unit kPa = nN/µm²).

Each material splits its energy into a part integrated with the full 2×2×2 rule
and a volumetric part that selectively reduced integration evaluates with one
point per hexahedron (as Abaqus C3D8 does), see ``problem.hyperelastic``.

The energies are written in the displacement gradient H = ∇u (F = I + H) as sums of
terms that each vanish to second order at H = 0: I₁ − 3 = 2 tr H + H:H, J − 1 =
tr H + I₂(H) + det H, ln J = (J − 1) − f(J − 1) with f(x) = x − ln(1 + x), and
J^(−2/3) − 1 = −(2/3)(J − 1) + h(J − 1) with h(x) = (1 + x)^(−2/3) − 1 + 2x/3, f and h
by their series near 0.  The
first-order parts, which cancel in the energy, are cancelled by hand, so that neither
the energy nor its derivatives (the stress, the tangent) subtract two numbers of
order one: the stress keeps its relative precision at any strain, down to the
smallest representable loads (written with F, a strain below ε ≈ 2e-16 is lost in
I + H, and a load of 6e-20 nN gave u ≈ 0).
"""

from __future__ import annotations

import dataclasses

import ufl

from fenicsfiber.errors import SceneError
from fenicsfiber.validation import require_non_negative, require_poisson, require_positive


#: Below this |x| the functions f and h are their series of SERIES_TERMS terms (the
#: truncation is below 1e-18 of the value there); above it their closed form loses at
#: most ε/SERIES_BOUND of the value.  More terms and a larger bound cost compile time
#: (measured: the Yeoh Jacobian's compile).
SERIES_BOUND = 1e-3
SERIES_TERMS = 6


def _x_minus_log1p(x):
    """f(x) = x − ln(1 + x) = x²/2 − x³/3 + …, of relative precision near x = 0."""
    series = 0.0
    for k in range(SERIES_TERMS + 1, 1, -1):  # Horner: Σ_{k=2}^{N+1} (−1)^k x^k / k
        series = x * ((-1) ** k / k + series)
    series = x * series
    return ufl.conditional(ufl.lt(abs(x), SERIES_BOUND), series, x - ufl.ln(1.0 + x))


def _power_minus_linear(x, a: float):
    """h(x) = (1 + x)^a − 1 − a x = Σ_{k≥2} C(a, k) x^k, of relative precision near x = 0."""
    coefficients, c = [], a
    for k in range(2, SERIES_TERMS + 2):  # C(a, k) = C(a, k − 1) (a − k + 1) / k
        c = c * (a - k + 1) / k
        coefficients.append(c)
    series = 0.0
    for c in reversed(coefficients):
        series = x * (c + series)
    series = x * series
    return ufl.conditional(ufl.lt(abs(x), SERIES_BOUND), series, (1.0 + x) ** a - 1.0 - a * x)


@dataclasses.dataclass(frozen=True)
class Kinematics:
    """Invariants of F = I + H from the displacement gradient H, each without the
    cancellation of forming I + H (module docstring)."""

    H: object

    @property
    def i1_minus_3(self):
        """I₁ − 3 = tr(FᵀF) − 3 = 2 tr H + H:H."""
        return 2.0 * ufl.tr(self.H) + ufl.inner(self.H, self.H)

    @property
    def second_invariant(self):
        """I₂(H) = ((tr H)² − tr(H²)) / 2."""
        return 0.5 * (ufl.tr(self.H) ** 2 - ufl.tr(self.H * self.H))

    @property
    def j_minus_1(self):
        """J − 1 = det(I + H) − 1 = tr H + I₂(H) + det H."""
        return ufl.tr(self.H) + self.second_invariant + ufl.det(self.H)

    @property
    def log_j(self):
        """ln J = (J − 1) − f(J − 1)."""
        return self.j_minus_1 - _x_minus_log1p(self.j_minus_1)

    @property
    def i1_minus_3_minus_2_log_j(self):
        """I₁ − 3 − 2 ln J = H:H − 2 (I₂ + det H) + 2 f(J − 1): second order in H."""
        return (ufl.inner(self.H, self.H) - 2.0 * (self.second_invariant + ufl.det(self.H))
                + 2.0 * _x_minus_log1p(self.j_minus_1))

    @property
    def isochoric_i1_minus_3(self):
        """Ī₁ − 3 = J^(−2/3) I₁ − 3.  With q = J^(−2/3) − 1 = −(2/3)(J − 1) + h(J − 1),
        h(x) = (1 + x)^(−2/3) − 1 + 2x/3, it is H:H − 2 (I₂ + det H) + 3 h + q (I₁ − 3):
        the first-order terms 2 tr H and −2 tr H cancelled by hand."""
        j_minus_1 = self.j_minus_1
        h = _power_minus_linear(j_minus_1, -2.0 / 3.0)
        q = -2.0 / 3.0 * j_minus_1 + h
        return (ufl.inner(self.H, self.H) - 2.0 * (self.second_invariant + ufl.det(self.H)) + 3.0 * h
                + q * self.i1_minus_3)


@dataclasses.dataclass(frozen=True)
class Yeoh:
    """Abaqus third-order reduced polynomial (Yeoh), docs/model.md §2.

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

    def energy_parts(self, H):
        """(deviatoric, volumetric) energy (kPa) of the displacement gradient H = ∇u."""
        k = Kinematics(H)
        s = k.isochoric_i1_minus_3
        deviatoric = self.C10 * s + self.C20 * s**2 + self.C30 * s**3
        volumetric = k.j_minus_1**2 / self.D1
        return deviatoric, volumetric


@dataclasses.dataclass(frozen=True)
class NeoHookean:
    """Compressible neo-Hookean, the fiber model's matrix term (docs/model.md §3).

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

    def energy_parts(self, H):
        """(deviatoric, volumetric) energy (kPa) of the displacement gradient H = ∇u."""
        k = Kinematics(H)
        deviatoric = 0.5 * self.G * k.i1_minus_3_minus_2_log_j
        volumetric = 0.5 * self.lame_lambda * k.log_j**2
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
