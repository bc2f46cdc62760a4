import numpy as np
import pytest
from dolfinx import mesh as dmesh
from mpi4py import MPI

from conftest import affine, no_dirichlet
from fenicsfiber.analysis.stress import StressSampler
from fenicsfiber.errors import SceneError
from fenicsfiber.materials import NeoHookean, Yeoh, continuum_material
from fenicsfiber.problem import HyperelasticProblem


def cauchy_at(material, F, volumetric_integration="full"):
    """σ from the UFL energy, evaluated through the problem's stress sampler."""
    domain = dmesh.create_box(MPI.COMM_SELF, [[0, 0, 0], [1, 1, 1]], [1, 1, 1], dmesh.CellType.hexahedron)
    problem = HyperelasticProblem(domain, material, no_dirichlet,
                                  parameters={"volumetric_integration": volumetric_integration})
    problem.u.interpolate(affine(F))
    sigma = StressSampler(problem).gauss()[0]
    problem.destroy()
    assert np.allclose(sigma, sigma[0], atol=1e-12)
    return sigma[0]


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
    assert m.shear_stress(gamma) == pytest.approx(tau, rel=1e-14)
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
