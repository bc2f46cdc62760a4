"""What the traction benchmarks share (imported by the scripts beside it): the four
metrics of a traction run, by short name, their relative difference, and runs saved in
folders named by their physics."""

from fenicsfiber.scenes import load_scene
from fenicsfiber.scenes.runner import saved_or_run

#: short name -> metrics.json key: FA displacement (µm), FA σ1 (nodal mean, Pa), Δα over the
#: top block, depth of |u| ≥ 0.9 µm (µm)
METRICS = {"u_FA": "fa_displacement_mean_um", "s1_FA": "fa_principal_stress_nodal_mean_Pa",
           "d_alpha": "delta_alpha_top_elements_to_fa_end", "depth": "depth_u_above_threshold_um"}


def relative_difference(value, reference):
    """|value / reference − 1|, or None where either is missing or the reference is 0."""
    if value is None or reference is None or reference == 0:
        return None
    return abs(value / reference - 1.0)


def saved_or_run_by_physics(scene_file, model: str, overrides: dict, comm) -> dict:
    """The metrics of ``scene_file`` with ``overrides``, run in (or reused from) a folder
    named by its physics fingerprint, so that the same physics under two names (two
    knobs' shared value, a layout's run in two studies) is run once."""
    physics = load_scene(scene_file, {**overrides, "name": "case"}).fingerprint
    return saved_or_run(load_scene(scene_file, {**overrides, "name": f"{model}_{physics}"}), comm, progress=False)
