"""What a whole-cell run reports (docs/model.md §8; µm, nN): ``|u|`` along radial lines at
the surface and down the column under the strongest-moving adhesion node, the far-field
decay exponent, the depth of sensing, and between two cells the displacement midway.

Point values come from ``analysis.traction.displacement_magnitude_at`` (collective, the
same on every partition).  A point outside a reduced model's part of the block is read
at its mirror image, where the symmetric field has the same ``|u|``.
"""

from __future__ import annotations

import numpy as np

from fenicsfiber.analysis.traction import _gather, depth_above, displacement_magnitude_at

#: Samples along a radial line.
RADIAL_SAMPLES = 241


def _into_model(points: np.ndarray, mirrors) -> np.ndarray:
    points = np.array(points, float)
    for axis, mirrored in enumerate(mirrors):
        if mirrored:
            points[:, axis] = np.abs(points[:, axis])
    return points


def radial_profile(gel, u, centre, angle_deg: float, depth: float = 0.0) -> np.ndarray:
    """(r µm, ``|u|`` µm) along the line from ``centre`` at ``angle_deg`` from the x axis, at
    ``depth`` µm below the top, out to 0.98 of the way to the block's edge."""
    g = gel.geometry
    theta = np.radians(angle_deg)
    direction = np.array([np.cos(theta), np.sin(theta)])
    # the edge along this line: the first of the four side planes it meets
    reach = min(((0.5 * g.lateral_size - np.sign(d) * c) / abs(d)) for c, d in zip(centre, direction) if d != 0.0)
    r = np.linspace(0.0, 0.98 * reach, RADIAL_SAMPLES)
    points = np.column_stack([centre[0] + r * direction[0], centre[1] + r * direction[1],
                              np.full_like(r, g.thickness - depth)])
    values = displacement_magnitude_at(u, _into_model(points, gel.mirrors))
    return None if values is None else np.column_stack([r, values])


def decay_exponent(profile: np.ndarray, r_min: float, r_max: float) -> dict:
    """n of ``|u|`` ∝ r^−n, least squares in log–log over r_min ≤ r ≤ r_max (µm)."""
    r, values = profile[:, 0], profile[:, 1]
    keep = (r >= r_min) & (r <= r_max) & (values > 0.0)
    if keep.sum() < 3:
        return {"decay_exponent": None, "decay_r_min_um": r_min, "decay_r_max_um": r_max, "decay_points": int(keep.sum())}
    slope, _ = np.polyfit(np.log(r[keep]), np.log(values[keep]), 1)
    return {"decay_exponent": float(-slope), "decay_r_min_um": float(r_min), "decay_r_max_um": float(r_max),
            "decay_points": int(keep.sum())}


def top_surface_nodes(gel, u) -> np.ndarray | None:
    """(x, y, u_x, u_y, u_z) of the top-surface nodes (rank 0; None elsewhere)."""
    V = u.function_space
    owned = V.dofmap.index_map.size_local
    X = V.tabulate_dof_coordinates()[:owned]
    top = np.isclose(X[:, 2], gel.geometry.thickness, atol=1e-6 * gel.geometry.thickness)
    values = u.x.array.reshape(-1, 3)[:owned]
    return _gather(gel.mesh.comm, np.column_stack([X[top, :2], values[top]]))


def sensing_depth(gel, u, threshold: float) -> tuple[float, tuple[float, float]]:
    """The deepest point below the top-surface node that moves most where ``|u|`` ≥
    ``threshold`` (µm), and that node's (x, y)."""
    surface = top_surface_nodes(gel, u)
    column = None
    if gel.mesh.comm.rank == 0:
        column = tuple(surface[np.argmax(np.linalg.norm(surface[:, 2:], axis=1)), :2])
    column = gel.mesh.comm.bcast(column, root=0)
    z = gel.lines[2]
    points = np.column_stack([np.full_like(z, column[0]), np.full_like(z, column[1]), z])
    values = displacement_magnitude_at(u, points)
    depth = None
    if gel.mesh.comm.rank == 0:
        depth = depth_above(gel.geometry.thickness - z, values, threshold)
    return gel.mesh.comm.bcast(depth, root=0), column


def cell_metrics(gel, u, layout, adhesions, threshold: float) -> tuple[dict, dict]:
    """The metrics of a finished cell run and its profiles (surface along the layout's
    ``profile_angle``, the same line 10 µm down, and for two cells the surface line from
    one to the other): (metrics, {name: (r, ``|u|``)}, rank 0's)."""
    centre = layout.centres()[0]
    reach = max(layout.radii) + 0.5 * layout.adhesion_size
    surface = radial_profile(gel, u, centre, layout.profile_angle)
    below = radial_profile(gel, u, centre, layout.profile_angle, depth=min(10.0, 0.5 * gel.geometry.thickness))
    depth, column = sensing_depth(gel, u, threshold)
    metrics = {"adhesions": len(adhesions), "sensing_depth_um": depth, "sensing_threshold_um": threshold,
               "sensing_column_xy_um": list(column)}
    if gel.mesh.comm.rank == 0:
        far = (reach + 3.0 * layout.adhesion_size, 0.25 * gel.geometry.lateral_size)
        metrics.update(decay_exponent(surface, *far))
        metrics["surface_displacement_max_um"] = float(surface[:, 1].max())
    profiles = {"surface": surface, "below": below}
    if layout.second_cell_distance:  # from the cell at +d/2 towards the other, through the midpoint
        profiles["between"] = radial_profile(gel, u, centre, 180.0)
        midway = displacement_magnitude_at(u, _into_model(np.array([[0.0, 0.0, gel.geometry.thickness]]),
                                                          gel.mirrors))
        if midway is not None:
            metrics["midway_displacement_um"] = float(midway[0])
    metrics = gel.mesh.comm.bcast(metrics, root=0)
    return metrics, profiles
