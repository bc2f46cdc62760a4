"""How large the boundary term of volume averaging is under the focal adhesion
(docs/model.md §3, §4): ‖Q‖ against ‖div σ‖ at the FA cells' Gauss points (kPa/µm).

div σ is taken of the nodal stress field (the Gauss-point stress extrapolated to each
element's nodes and averaged, as the nodal stress metrics use it), in the deformed
configuration: ∂σ_ij/∂x_j = ∂σ_ij/∂X_K (F⁻¹)_Kj.  Gathered to rank 0 and broadcast, so
the numbers do not depend on the partition.
"""

from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem

from fenicsfiber import jit
from fenicsfiber.analysis.traction import fa_cells
from fenicsfiber.problem.hyperelastic import FULL_DEGREE


def stress_divergence(problem, nodal_stress: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """div σ (cells, Gauss points, 3) of the nodal stress field ``nodal_stress`` (this
    rank's P1 dofs, owned and ghost, 3, 3; kPa) at the Gauss points of ``cells``."""
    import basix

    domain = problem.domain
    sigma = fem.Function(fem.functionspace(domain, ("Lagrange", 1, (3, 3))))
    sigma.x.array[:] = nodal_stress.reshape(-1)
    F = ufl.Identity(3) + ufl.grad(problem.u)
    i, j, K = ufl.indices(3)
    div = ufl.as_vector(ufl.grad(sigma)[i, j, K] * ufl.inv(F)[K, j], i)
    points, _ = basix.make_quadrature(basix.CellType.hexahedron, FULL_DEGREE)
    return jit.expression(div, points).eval(domain, cells).reshape(len(cells), len(points), 3)


def boundary_term_metrics(gel_mesh, problem, nodal_stress: np.ndarray) -> dict:
    """Over the FA cells' Gauss points: mean and max of ‖Q‖ / ‖div σ‖ point by point,
    and the means of ‖Q‖ and ‖div σ‖ (kPa/µm); {} where the material has no boundary
    term (collective)."""
    comm = gel_mesh.mesh.comm
    Q = problem.material.boundary_term_gauss()
    if Q is None:
        return {}
    cells = fa_cells(gel_mesh)
    q = np.linalg.norm(Q.reshape(-1, len(problem.material.points), 3)[cells], axis=-1).ravel()
    d = np.linalg.norm(stress_divergence(problem, nodal_stress, cells), axis=-1).ravel()
    parts = comm.gather(np.column_stack([q, d]), root=0)
    result = None
    if comm.rank == 0:
        q, d = np.concatenate(parts).T
        ratio = q / np.maximum(d, np.finfo(float).tiny)
        result = {"boundary_term_ratio_fa_mean": float(ratio.mean()),
                  "boundary_term_ratio_fa_max": float(ratio.max()),
                  "boundary_term_fa_mean_kPa_per_um": float(q.mean()),
                  "stress_divergence_fa_mean_kPa_per_um": float(d.mean())}
    return comm.bcast(result, root=0)


#: A study row's fields and the metrics they are read from
STUDY_FIELDS = {"u_fa_um": "fa_displacement_mean_um", "s1_fa_Pa": "fa_principal_stress_nodal_mean_Pa",
                "depth_um": "depth_u_above_threshold_um", "u_max_um": "top_displacement_max_um",
                "delta_alpha": "delta_alpha_top_elements_to_fa_end",
                "newton_iterations": "newton_iterations", "network_iterations": "network_iterations",
                "wall_s": "wall_time_s", "q_ratio_mean": "boundary_term_ratio_fa_mean",
                "q_ratio_max": "boundary_term_ratio_fa_max", "q_mean_kPa_per_um": "boundary_term_fa_mean_kPa_per_um",
                "div_sigma_mean_kPa_per_um": "stress_divergence_fa_mean_kPa_per_um"}


def study_row(model: str, thickness: float, term: bool, metrics: dict) -> dict:
    """One row of the study (benchmarks/boundary_term.py) from a traction run's metrics."""
    return {"model": model, "thickness_um": thickness, "boundary_term": term,
            **{field: metrics.get(source) for field, source in STUDY_FIELDS.items()}}


#: The columns of ``study_table``
STUDY_COLUMNS = ["model", "h µm", "term", "ū_FA µm", "paper", "σ1_FA Pa", "paper", "depth µm", "paper", "Δα",
                 "paper", "growth/Delaunay ū_FA", "paper", "‖Q‖/‖div σ‖ mean", "max", "Newton its", "wall s",
                 "wall / term off"]


def study_table(rows: list[dict]) -> list[list]:
    """The rows of benchmarks/boundary_term.py's comparison (one per model, thickness and
    switch) as a table beside the paper's Table 2, depths and Δα (``STUDY_COLUMNS``)."""
    from fenicsfiber.analysis.paper import DELTA_ALPHA_TOP, DEPTH_09, at_thickness, table2

    by = {(r["model"], r["thickness_um"], r["boundary_term"]): r for r in rows}
    table = []
    for (model, h, term), r in sorted(by.items()):
        paper = table2(model, h)
        pair = by.get(("growth", h, term)), by.get(("delaunay", h, term))
        ratio = pair[0]["u_fa_um"] / pair[1]["u_fa_um"] if None not in pair else None
        papers = table2("growth", h), table2("delaunay", h)
        paper_ratio = papers[0][0] / papers[1][0] if None not in papers else None
        off = by.get((model, h, False))
        table.append([model, h, "on" if term else "off", r["u_fa_um"], paper and paper[0], r["s1_fa_Pa"],
                      paper and paper[2], r["depth_um"], at_thickness(DEPTH_09, model, h), r["delta_alpha"],
                      at_thickness(DELTA_ALPHA_TOP, model, h), ratio, paper_ratio, r.get("q_ratio_mean"),
                      r.get("q_ratio_max"), r["newton_iterations"], r["wall_s"],
                      r["wall_s"] / off["wall_s"] if off else None])
    return table


def study_saturation(rows: list[dict]) -> list[list]:
    """u_inf and h_crit of each model with the term off and on (the fit of §4 over the
    study's thicknesses) beside the paper's Table 3: [model, term, u_inf, paper, h_crit,
    paper]."""
    from fenicsfiber.analysis.paper import TABLE3
    from fenicsfiber.analysis.thickness import fit_saturation

    table = []
    for model in sorted({r["model"] for r in rows}):
        for term in (False, True):
            runs = sorted((r["thickness_um"], r["u_max_um"]) for r in rows
                          if r["model"] == model and r["boundary_term"] == term and r.get("u_max_um") is not None)
            if len(runs) >= 2:
                fit = fit_saturation(*map(list, zip(*runs)))
                paper = TABLE3.get(model, (None, None))
                table.append([model, "on" if term else "off", fit["u_inf_um"], paper[0], fit["h_crit_um"], paper[1]])
    return table
