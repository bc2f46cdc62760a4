"""What the traction benchmarks compare (imported by the scripts beside it): the four
metrics of a traction run, by short name, and their relative difference."""

#: short name -> metrics.json key: FA displacement (µm), FA σ1 (nodal mean, Pa), Δα over the
#: top block, depth of |u| ≥ 0.9 µm (µm)
METRICS = {"u_FA": "fa_displacement_mean_um", "s1_FA": "fa_principal_stress_nodal_mean_Pa",
           "d_alpha": "delta_alpha_top_elements_to_fa_end", "depth": "depth_u_above_threshold_um"}


def relative_difference(value, reference):
    """|value / reference − 1|, or None where either is missing or the reference is 0."""
    if value is None or reference is None or reference == 0:
        return None
    return abs(value / reference - 1.0)
