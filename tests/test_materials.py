import numpy as np
import pytest
from dolfinx import mesh as dmesh
from mpi4py import MPI

from conftest import affine, no_dirichlet
from fenicsfiber.analysis.stress import StressSampler
from fenicsfiber.errors import SceneError
from fenicsfiber.materials import NeoHookean, Yeoh, continuum_material
from fenicsfiber.problem import HyperelasticProblem


def cauchy_at(material, F, volumetric_integration="full", interpolate=None):
    """σ from the UFL energy, evaluated through the problem's stress sampler."""
    domain = dmesh.create_box(MPI.COMM_SELF, [[0, 0, 0], [1, 1, 1]], [1, 1, 1], dmesh.CellType.hexahedron)
    problem = HyperelasticProblem(domain, material, no_dirichlet,
                                  parameters={"volumetric_integration": volumetric_integration})
    problem.u.interpolate(interpolate or affine(F))
    sigma = StressSampler(problem).gauss()[0]
    problem.destroy()
    assert np.allclose(sigma, sigma[0], rtol=1e-12, atol=1e-12 * np.abs(sigma).max())
    return sigma[0]


def cauchy_of_gradient(material, H, volumetric_integration="full"):
    """σ at u = H X, H given as it is (forming F = I + H first would lose a small H)."""
    H = np.asarray(H)
    return cauchy_at(material, None, volumetric_integration, interpolate=lambda X: H @ X)


def yeoh_cauchy(m: Yeoh, F):
    """Independent closed form: σ = (2/J) W1 dev(B̄) + (2/D1)(J − 1) I."""
    J = np.linalg.det(F)
    Bbar = J ** (-2 / 3) * F @ F.T
    s = np.trace(Bbar) - 3
    W1 = m.C10 + 2 * m.C20 * s + 3 * m.C30 * s**2
    return 2 / J * W1 * (Bbar - np.trace(Bbar) / 3 * np.eye(3)) + 2 / m.D1 * (J - 1) * np.eye(3)


def test_yeoh_parameters():
    m = Yeoh()
    assert m.bulk_modulus == pytest.approx(12.913, rel=1e-4)  # kPa
    assert m.D1 * 1e-3 == pytest.approx(1.549e-4, rel=1e-3)  # Pa⁻¹


@pytest.mark.parametrize("gamma", [0.1, 0.3, 0.5])
def test_yeoh_simple_shear(gamma):
    m = Yeoh()
    F = np.eye(3)
    F[0, 1] = gamma
    sigma = cauchy_at(m, F)
    tau = 2 * gamma * (m.C10 + 2 * m.C20 * gamma**2 + 3 * m.C30 * gamma**4)
    assert sigma[0, 1] == pytest.approx(tau, rel=1e-12)
    assert np.allclose(sigma, yeoh_cauchy(m, F), atol=1e-12)


@pytest.mark.parametrize("stretch", [0.8, 1.1, 1.4])
@pytest.mark.parametrize("integration", ["full", "reduced"])
def test_yeoh_uniaxial(stretch, integration):
    m = Yeoh()
    F = np.diag([stretch, stretch**-0.45, stretch**-0.45])
    assert np.allclose(cauchy_at(m, F, integration), yeoh_cauchy(m, F), rtol=1e-11, atol=1e-12)


def test_neo_hookean_general_deformation():
    m = NeoHookean()
    rng = np.random.default_rng(1)
    F = np.eye(3) + 0.2 * rng.standard_normal((3, 3))
    J = np.linalg.det(F)
    lam = 2 * m.G * m.nu / (1 - 2 * m.nu)
    expected = m.G / J * (F @ F.T - np.eye(3)) + lam * np.log(J) / J * np.eye(3)
    assert np.allclose(cauchy_at(m, F), expected, rtol=1e-11, atol=1e-13)
    F_shear = np.eye(3)
    F_shear[0, 1] = 0.4
    assert cauchy_at(m, F_shear)[0, 1] == pytest.approx(m.shear_stress(0.4), rel=1e-12)


@pytest.mark.parametrize("kwargs, field", [({"nu": 0.5}, "nu"), ({"nu": -1.0}, "nu"), ({"C10": 0.0}, "C10"),
                                           ({"C20": -0.1}, "C20")])
def test_bad_yeoh(kwargs, field):
    with pytest.raises(SceneError, match=f"material.{field}"):
        Yeoh(**kwargs)


def test_material_factory_rejects_unknowns():
    with pytest.raises(SceneError, match="material.type"):
        continuum_material("mooney")
    with pytest.raises(SceneError, match="C10"):
        continuum_material("neo_hookean", C10=1.0)


def linear_elastic(mu, lam, H):
    strain = 0.5 * (H + H.T)
    return 2 * mu * strain + lam * np.trace(strain) * np.eye(3)


@pytest.mark.parametrize("material", [Yeoh(), NeoHookean()])
@pytest.mark.parametrize("size", [1e-300, 1e-20, 1e-12])
def test_a_small_strain_keeps_its_digits(material, size):
    """Written with F = I + H, a strain below ε was lost in I + H: at 6e-20 nN the gel
    answered u ≈ 0.  Now σ is the small-strain (linear elastic) stress to round-off."""
    H = size * np.random.default_rng(3).standard_normal((3, 3))
    if isinstance(material, Yeoh):
        mu = material.initial_shear_modulus
        lam = material.bulk_modulus - 2 * mu / 3
    else:
        mu, lam = material.G, material.lame_lambda
    expected = linear_elastic(mu, lam, H)
    for rule in ("full", "reduced"):
        sigma = cauchy_of_gradient(material, H, rule)
        # the nonlinear terms are of relative size |H| (1e-12 at most here)
        assert np.abs(sigma - expected).max() <= 1e-11 * np.abs(expected).max(), rule


@pytest.mark.parametrize("material", [Yeoh(), NeoHookean()])
def test_the_series_and_the_closed_form_agree_at_their_switch(material):
    """ln J and J^(-2/3) are series below |J - 1| = SERIES_BOUND, closed forms above."""
    from fenicsfiber.materials.continuum import SERIES_BOUND

    H = np.array([[1.0, 0.5, -0.3], [0.0, 0.0, 0.7], [0.0, 0.0, 0.0]])  # J - 1 = s at s H, exactly
    sides = []
    for scale in (SERIES_BOUND * (1 - 1e-9), SERIES_BOUND * (1 + 1e-9)):
        F = np.eye(3) + scale * H
        assert (abs(np.linalg.det(F) - 1) < SERIES_BOUND) == (scale < SERIES_BOUND)
        sides.append(cauchy_of_gradient(material, scale * H))
        if isinstance(material, Yeoh):  # the closed form written in F: right at this strain
            assert np.allclose(sides[-1], yeoh_cauchy(material, F), rtol=1e-9, atol=1e-9 * np.abs(sides[-1]).max())
    assert np.abs(sides[0] - sides[1]).max() <= 1e-8 * np.abs(sides[0]).max()
