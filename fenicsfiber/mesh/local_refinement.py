"""The gel's x–y section refined only locally (``geometry.layout = "local"``; µm).

The tensor layout (gel.py) runs every node line through the whole block, so the
refined region's 0.6 µm columns reach the bottom of the gel and its rows reach the far
face: at h = 200 µm 3776 cells, most of them long thin ones where the gel barely moves.
Here only the refined region x ∈ [0, refined_length], y ∈ [h − refined_depth, h] is a
structured patch (a row deeper where needed, below), with the tensor layout's x node lines (the FA band edges among
them); the rest of the section is an unstructured all-quadrilateral mesh whose size
grows with the distance from that patch, min(coarse, fine·rate + (rate − 1)·d) with
d = |(dx, DEPTH_GRADING·dy)| (the tensor layout's geometric grading, as a size field,
slower in depth).  695 / 933 / 1009 / 1715 cells at h = 10 / 30 / 50 / 200 µm against
826 / 1239 / 1534 / 3776.

Gmsh's full-quad recombination ("blossom full-quad") needs an even number of segments on
every curve of the unstructured surface, so the patch has an even number of rows (at the
paper's 5 µm and 0.6 µm: the tensor layout's 9 rows of 0.56 µm and a tenth below them,
down to 5.56 µm; the FA's elements are the tensor layout's), an odd
number of columns gets its last column split in two (not at the paper's sizes: 40), and
the outer curves are meshed here, from the same size field, with even counts.
"""

from __future__ import annotations

import numpy as np

#: The size grows this much slower with depth below the patch than sideways: the depth
#: of |u| ≥ 0.9 µm reaches 15 µm (Delaunay) to 41 µm (growth) at h = 200 µm.  Measured,
#: Delaunay h = 200 µm, default preset, 1 rank, against the same layout at growth rate
#: 1.05 (2384 cells): 1.0 (1577 cells) ū_FA 2.3e-3, depth 4.1e-2 off; 0.5 (1715) 1.2e-3,
#: 2.0e-3; 0.35 (1825) 1.0e-3, 1.9e-2 (the depth below the patch moves by ~2 % between
#: unstructured meshes of about this size); the tensor layout (3776) 5.2e-4, 5.1e-3.
DEPTH_GRADING = 0.5

#: Gmsh's Frontal-Delaunay for quads and its blossom full-quad recombination.
FRONTAL_QUAD, BLOSSOM_FULL_QUAD = 8, 3


def extrusion_layers(nodes: np.ndarray) -> tuple[list[int], list[float]]:
    """Gmsh ``extrude`` layers (one element each) whose node lines are ``nodes``."""
    rel = (nodes[1:] - nodes[0]) / (nodes[-1] - nodes[0])
    return [1] * len(rel), list(rel)


def even_rows(rows: np.ndarray) -> np.ndarray:
    """The tensor layout's rows of the refined region (uniform), one more of the same
    height below them where their count is odd, or, where the gel is too thin for that
    (less than two rows left below), one more row in the same depth."""
    if (len(rows) - 1) % 2 == 0:
        return rows
    height = rows[1] - rows[0]
    if rows[0] >= 2.0 * height:  # no sliver left below
        return np.linspace(rows[0] - height, rows[-1], len(rows) + 1)
    return np.linspace(rows[0], rows[-1], len(rows) + 1)


def target_size(geometry, bottom_y: float, x, y):
    """Element size (µm) at (x, y) outside the patch (bottom edge at ``bottom_y``):
    fine·rate next to it, growing by (rate − 1) per µm of distance up to coarse_size."""
    g = geometry
    dx = np.maximum(np.asarray(x) - g.refined_length, 0.0)
    dy = np.maximum(bottom_y - np.asarray(y), 0.0)
    return np.minimum(g.coarse_size, g.fine_size * g.growth_rate
                      + (g.growth_rate - 1.0) * np.hypot(dx, DEPTH_GRADING * dy))


def even_nodes(geometry, bottom_y: float, start, end) -> np.ndarray:
    """Relative positions (0 … 1) of the nodes on the segment start → end that follow
    ``target_size``: an even number of segments, each of about one local size."""
    t = np.linspace(0.0, 1.0, 2001)
    points = np.outer(1.0 - t, start) + np.outer(t, end)
    inverse = 1.0 / target_size(geometry, bottom_y, points[:, 0], points[:, 1])
    length = float(np.hypot(end[0] - start[0], end[1] - start[1]))
    count = np.concatenate([[0.0], np.cumsum(0.5 * (inverse[1:] + inverse[:-1]) * np.diff(t) * length)])
    segments = max(2, 2 * int(round(count[-1] / 2.0)))
    return np.interp(np.linspace(0.0, count[-1], segments + 1), count, t)


def add_section(gmsh, geometry, x_patch: np.ndarray, y_patch: np.ndarray) -> list[int]:
    """The x–y section (z = 0) in the current Gmsh model: the structured patch with the
    tensor layout's node lines ``x_patch`` × ``y_patch`` of the refined region (made even,
    module docstring) and the unstructured rest.  Returns the surface tags."""
    g = geometry
    geo = gmsh.model.geo
    L, h, rl = g.length, g.thickness, g.refined_length
    rows = even_rows(y_patch)
    bottom_y = rows[0]
    if bottom_y > 0.0 and (len(x_patch) - 1) % 2:  # its bottom edge borders the outer region too
        x_patch = np.insert(x_patch, -1, 0.5 * (x_patch[-2] + x_patch[-1]))  # split its last column
    corner = geo.addPoint(0.0, bottom_y, 0.0)
    base = geo.extrude([(0, corner)], rl, 0.0, 0.0, *extrusion_layers(x_patch), recombine=True)
    base_end, patch_bottom = base[0][1], base[1][1]
    sheet = geo.extrude([(1, patch_bottom)], 0.0, h - bottom_y, 0.0, *extrusion_layers(rows), recombine=True)
    patch, patch_right = sheet[1][1], sheet[2][1]  # lateral lines: from the line's end point first

    # the outer region's boundary, counter-clockwise, from a patch corner back to one: new
    # lines extruded point to point (their nodes from even_nodes), closed along the patch
    deep, long = bottom_y > 0.0, rl < L
    if not (deep or long):
        return [patch]
    if deep:
        path = [(0.0, bottom_y), (0.0, 0.0), (L, 0.0)] + ([(L, h), (rl, h)] if long else [(L, bottom_y)])
        start, closing = corner, ([-patch_right] if long else []) + [-patch_bottom]
    else:
        path, start, closing = [(rl, 0.0), (L, 0.0), (L, h), (rl, h)], base_end, [-patch_right]
    curves, point = [], start
    for a, b in zip(path[:-1], path[1:]):
        nodes = even_nodes(g, bottom_y, a, b)
        made = geo.extrude([(0, point)], b[0] - a[0], b[1] - a[1], 0.0, *extrusion_layers(nodes))
        point = made[0][1]
        curves.append(made[1][1])
    geo.removeAllDuplicates()  # the last new point is the patch corner it ends on
    outer = geo.addPlaneSurface([geo.addCurveLoop(curves + closing)])
    geo.mesh.setRecombine(2, outer)
    geo.synchronize()

    field = gmsh.model.mesh.field
    size = field.add("MathEval")  # target_size, in Gmsh's expression syntax
    n = {key: f"{float(value):.17g}" for key, value in dict(
        coarse=g.coarse_size, first=g.fine_size * g.growth_rate, slope=g.growth_rate - 1.0, right=rl,
        bottom=bottom_y, depth=DEPTH_GRADING).items()}
    field.setString(size, "F", f"Min({n['coarse']}, {n['first']} + {n['slope']} * Sqrt(Max(x - {n['right']}, 0)^2"
                               f" + ({n['depth']} * Max({n['bottom']} - y, 0))^2))")
    field.setAsBackgroundMesh(size)
    for option in ("MeshSizeExtendFromBoundary", "MeshSizeFromPoints", "MeshSizeFromCurvature"):
        gmsh.option.setNumber(f"Mesh.{option}", 0)
    gmsh.option.setNumber("Mesh.Algorithm", FRONTAL_QUAD)
    gmsh.option.setNumber("Mesh.RecombinationAlgorithm", BLOSSOM_FULL_QUAD)
    return [patch, outer]
