import numpy as np
import pytest

from fenicsfiber.analysis import paper
from fenicsfiber.analysis.stress import StressSampler, max_principal
from fenicsfiber.analysis.thickness import fit_saturation, normalised, saturation_curve
from fenicsfiber.analysis.traction import depth_above


def test_depth_above_interpolates_crossing():
    depth = np.array([0.0, 1.0, 2.0, 3.0])
    values = np.array([2.0, 1.5, 0.5, 0.1])
    assert depth_above(depth, values, 0.9) == pytest.approx(1.6)
    assert depth_above(depth[::-1], values[::-1], 0.9) == pytest.approx(1.6)
    assert depth_above(depth, values, 5.0) == 0.0
    assert depth_above(depth, values, 0.05) == 3.0


def test_saturation_fit_recovers_parameters():
    h = np.array([10.0, 30.0, 50.0, 200.0])
    fit = fit_saturation(h, saturation_curve(h, 2.27, 1.66))
    assert fit["u_inf_um"] == pytest.approx(2.27, rel=1e-6)
    assert fit["h_crit_um"] == pytest.approx(1.66, rel=1e-5)
    # at h = h_crit the curve is at half of u_inf (the paper's definition)
    assert saturation_curve(1.66, 2.27, 1.66) == pytest.approx(2.27 / 2)
    with pytest.raises(ValueError):
        fit_saturation([10.0], [1.0])


def test_paper_displacement_rise_is_the_texts():
    # §3.2: "7.1 % between the 50 µm and 200 µm gels for the growth network model, …
    # only a 3.8 % increase for the Delaunay network model and no change for the continuum"
    rises = [paper.displacement_rise(m) for m in ("growth", "delaunay", "continuum")]
    assert [round(100 * r, 1) for r in rises] == [7.1, 3.8, 0.0]
    assert paper.displacement_rise("growth", 50.0, 75.0) is None


def test_paper_continuum_table_fits_as_model_md_says():
    # docs/model.md §5: Table 2's continuum means fit h_crit ≈ 2.6 µm, not the paper's 1.66.
    hs = [10, 30, 50, 200]
    fit = fit_saturation(hs, [paper.table2("continuum", h)[0] for h in hs])
    assert fit["h_crit_um"] == pytest.approx(2.6, abs=0.3)


def test_max_principal():
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    sigma = Q @ np.diag([-1.0, 0.5, 2.0]) @ Q.T
    assert max_principal(sigma) == pytest.approx(2.0)
    assert max_principal(np.stack([sigma, -sigma])).tolist() == pytest.approx([2.0, 1.0])


def test_nodal_extrapolation_is_exact_for_trilinear_fields():
    from dolfinx import mesh as dmesh
    from mpi4py import MPI

    from conftest import no_dirichlet
    from fenicsfiber.materials import Yeoh
    from fenicsfiber.problem import HyperelasticProblem

    domain = dmesh.create_box(MPI.COMM_WORLD, [[0, 0, 0], [2, 1, 1]], [4, 2, 2], dmesh.CellType.hexahedron)
    problem = HyperelasticProblem(domain, Yeoh(), no_dirichlet)
    sampler = StressSampler(problem)
    # Gauss-point "stress" sampled from a trilinear global field: extrapolation must return it at nodes
    import ufl
    from dolfinx import fem

    x_gauss = fem.Expression(ufl.SpatialCoordinate(domain), sampler.points).eval(domain, sampler.cells)
    x_gauss = x_gauss.reshape(len(sampler.cells), -1, 3)
    field = lambda x: x[..., 0] * x[..., 1] + 2 * x[..., 2] - x[..., 0] * x[..., 1] * x[..., 2]
    gauss = np.zeros((len(sampler.cells), 8, 3, 3))
    gauss[..., 0, 1] = gauss[..., 1, 0] = field(x_gauss)
    nodal = sampler.nodal(gauss)
    X = problem.V.tabulate_dof_coordinates()
    assert np.allclose(nodal[:, 0, 1], field(X), atol=1e-12)
    problem.destroy()


@pytest.mark.parametrize("layout", ["tensor", "local"])
def test_depth_of_a_linear_field_is_exact_below_the_refined_patch(layout):
    """|u| = a + b·y (exact in Q1 on any hexahedral mesh) crosses 0.9 µm at depth 0.6 h,
    30 µm below the top of a 50 µm gel: far below the refined patch, where the local
    layout has no node columns and the depth comes from points inside the cells."""
    import dolfinx.fem as fem

    from fenicsfiber.analysis.traction import traction_metrics
    from fenicsfiber.mesh import GelGeometry, build_gel_mesh

    h = 50.0
    gel = build_gel_mesh(GelGeometry(thickness=h, fine_size=1.0, coarse_size=6.0, layout=layout))
    V = fem.functionspace(gel.mesh, ("Lagrange", 1, (3,)))
    u = fem.Function(V)
    u.interpolate(lambda X: np.vstack([0.1 + 2.0 / h * X[1], np.zeros_like(X[0]), np.zeros_like(X[0])]))
    metrics = traction_metrics(gel, u)
    assert metrics["depth_u_above_threshold_um"] == pytest.approx(0.6 * h, rel=1e-9)
    assert metrics["fa_displacement_mean_um"] == pytest.approx(2.1, rel=1e-12)
