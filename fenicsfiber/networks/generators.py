"""Seeded network generators in the cube [−0.5, 0.5]³ (docs/model.md §3).

- Delaunay: random points in a box larger than the cube, Delaunay tetrahedralisation
  (scipy); the edges of the seeds inside the cube are the fibers, their outside seeds
  the boundary nodes (or, ``boundary = "clip"``, every edge clipped to the cube with
  the cut points as boundary nodes); only clusters touching the boundary are kept.
- Growth: random nucleation points with random directions; fibers grow from both
  ends; a tip that comes within ``capture_radius`` of another fiber stops there and
  crosslinks (a T-junction splitting the met fiber); a tip reaching a cube face
  becomes a boundary node.

Both end with ``clean_network``: only clusters touching the boundary, no dangling
(degree-1) interior nodes, and degree-2 interior nodes merged into one fiber.
"""

from __future__ import annotations

import numpy as np

from fenicsfiber.networks.network import BOUNDARY_TOLERANCE, Network

#: Defaults tuned against the paper's statistics table (tests/test_generators.py).
#: Delaunay: clipped at the faces, no setting reaches the paper's 470 fibers of mean
#: length 0.38.  A straight-fiber network of total length L in the unit cube crosses its
#: faces about 3 L times (Cauchy–Crofton; fewer where the box ends near the faces), and
#: each crossing is a stub; and a Delaunay tessellation with n edges per unit volume has a
#: mean edge of about 1.29 (7.7/n)^(1/3), 0.33 at n = 470.  Clipped libraries gave at most
#: ~140 in total (mean 0.30, the stubs); kept whole, the edges of 41 uniform seeds in the
#: cube give 470 fibers of mean 0.385 (total 181), with the box twice the cube's side so
#: that every seed near a face has its full Delaunay star.
DELAUNAY_DEFAULTS = {"points": 41.0, "margin": 0.5, "spacing": 0.0, "boundary": "seed"}
GROWTH_DEFAULTS = {"seeds": 190, "capture_radius": 0.0225, "step": 0.01, "min_fiber_length": 0.02}


#: Nodes closer than this (nondimensional) are one node.
MERGE_DISTANCE = 1e-6


def _on_boundary(nodes):
    """On a cube face or outside the cube (a Delaunay seed that ends a whole fiber)."""
    return np.any(np.abs(nodes) >= 0.5 - BOUNDARY_TOLERANCE, axis=1)


def _clip_segment(p, q):
    """The part of segment p→q inside the cube as (a, b) parameters in [0, 1], or None."""
    d = q - p
    t0, t1 = 0.0, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-15:
            if abs(p[k]) > 0.5:
                return None
            continue
        ta, tb = sorted(((-0.5 - p[k]) / d[k], (0.5 - p[k]) / d[k]))
        t0, t1 = max(t0, ta), min(t1, tb)
    return (t0, t1) if t1 - t0 > 1e-9 else None


def clean_network(nodes: np.ndarray, fibers: np.ndarray, min_fiber_length: float = 0.0) -> Network:
    """Keep the clusters that touch the boundary, drop dangling interior nodes
    repeatedly, merge degree-2 interior nodes (the two fibers become one straight
    fiber between the outer nodes), and renumber.  Fibers shorter than
    ``min_fiber_length`` are first collapsed into one crosslink (onto the boundary
    node if they touch one): such stiff short links between two T-junctions form
    local mechanisms that stall the equilibrium solver."""
    from scipy.spatial import cKDTree

    nodes = np.asarray(nodes, float)
    fibers = np.asarray(fibers, np.int64)
    # coincident nodes (a tip that lands on another fiber's end) become one node
    same = np.arange(len(nodes))
    pairs = [(a, b, True) for a, b in sorted(cKDTree(nodes).query_pairs(MERGE_DISTANCE))]
    if min_fiber_length > 0.0:
        lengths = np.linalg.norm(nodes[fibers[:, 1]] - nodes[fibers[:, 0]], axis=1)
        pairs += [(a, b, False) for a, b in fibers[lengths < min_fiber_length].tolist()]
    on_face = _on_boundary(nodes)
    for a, b, coincident in pairs:
        ra, rb = _root(same, a), _root(same, b)
        if ra == rb or (on_face[ra] and on_face[rb] and not coincident):
            continue  # a short fiber between two boundary nodes stays
        keep, drop = (ra, rb) if on_face[ra] or (not on_face[rb] and ra < rb) else (rb, ra)
        if not on_face[keep]:
            nodes[keep] = 0.5 * (nodes[keep] + nodes[drop])
        same[drop] = keep
    fibers = np.array([[_root(same, a), _root(same, b)] for a, b in fibers], np.int64).reshape(-1, 2)
    boundary = _on_boundary(nodes)
    # onto the face exactly (cut points and growth tips sit on it to rounding); boundary
    # nodes outside the cube stay where they are
    on_plane = np.abs(np.abs(nodes) - 0.5) <= BOUNDARY_TOLERANCE
    nodes = np.where(on_plane, 0.5 * np.sign(nodes), nodes)
    fibers = fibers[fibers[:, 0] != fibers[:, 1]]
    fibers = np.unique(np.sort(fibers, axis=1), axis=0)
    while True:  # pruning can leave degree-2 nodes and merging can leave dangling ones
        pruned = _prune(nodes, fibers, boundary)
        merged = _merge_degree_two(pruned, boundary)
        done = len(merged) == len(fibers)  # neither step can add fibers
        fibers = merged
        if done:
            break
    used = np.unique(fibers)
    renumber = -np.ones(len(nodes), np.int64)
    renumber[used] = np.arange(len(used))
    return Network(nodes[used], renumber[fibers], boundary[used])


def _root(parent, i):
    while parent[i] != i:
        i = parent[i]
    return i


def _prune(nodes, fibers, boundary):
    """Drop clusters that do not touch the boundary and dangling interior nodes, repeatedly."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(nodes)
    while len(fibers):
        graph = coo_matrix((np.ones(len(fibers)), (fibers[:, 0], fibers[:, 1])), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        keep = np.isin(label[fibers[:, 0]], np.unique(label[boundary]))
        degree = np.bincount(fibers[keep].ravel(), minlength=n)
        dangling = (degree == 1) & ~boundary
        drop = ~keep | dangling[fibers[:, 0]] | dangling[fibers[:, 1]]
        if not drop.any():
            break
        fibers = fibers[~drop]
    return fibers


def _merge_degree_two(fibers, boundary):
    """Replace each interior node with two fibers by one fiber between its neighbours
    (if that fiber exists already, both are dropped and pruning goes on)."""
    edges = {tuple(f) for f in fibers.tolist()}
    incident = {}
    for a, b in edges:
        incident.setdefault(a, set()).add((a, b))
        incident.setdefault(b, set()).add((a, b))
    for node in [v for v, inc in incident.items() if len(inc) == 2 and not boundary[v]]:
        inc = incident[node]
        if len(inc) != 2:
            continue
        (a1, b1), (a2, b2) = inc
        u, w = (a1 if b1 == node else b1), (a2 if b2 == node else b2)
        for e in inc.copy():
            edges.discard(e)
            for v in e:
                incident[v].discard(e)
        new = (min(u, w), max(u, w))
        if new not in edges:
            edges.add(new)
            incident[u].add(new)
            incident[w].add(new)
    return np.array(sorted(edges), np.int64).reshape(-1, 2)


def hard_core_points(rng, count: int, low: float, high: float, spacing: float, existing=None,
                     outside_unit_cube: bool = False) -> np.ndarray:
    """Random sequential addition: up to ``count`` uniform points in [low, high]³ (only
    those outside the unit cube if ``outside_unit_cube``), no two closer than ``spacing``
    to each other or to ``existing`` (candidates that come too close are rejected)."""
    points = np.empty((count, 3))
    others = np.empty((0, 3)) if existing is None else np.asarray(existing, float)
    n, tries = 0, 0
    while n < count and tries < 200 * count:
        tries += 1
        p = rng.uniform(low, high, 3)
        if outside_unit_cube and np.all(np.abs(p) < 0.5):
            continue
        near = np.concatenate([others, points[:n]]) if spacing > 0.0 else others[:0]
        if len(near) == 0 or np.min(np.sum((near - p) ** 2, axis=1)) >= spacing**2:
            points[n] = p
            n += 1
    return points[:n]


#: How a Delaunay edge that leaves the cube ends: at its outside seed (``"seed"``, the
#: fiber kept whole) or at the cut point on the face (``"clip"``, a stub).
DELAUNAY_BOUNDARIES = ("seed", "clip")


def delaunay_network(rng: np.random.Generator, points: float = DELAUNAY_DEFAULTS["points"],
                     margin: float = DELAUNAY_DEFAULTS["margin"],
                     spacing: float = DELAUNAY_DEFAULTS["spacing"],
                     boundary: str = DELAUNAY_DEFAULTS["boundary"]) -> Network:
    """Delaunay network: ``points`` seeds in the unit cube and as many per unit volume in
    the shell out to [−0.5 − margin, 0.5 + margin]³ (fixed counts in both, so the fiber
    count varies little), no two closer than ``spacing`` (0: uniform).
    ``boundary = "seed"``: the fibers are the Delaunay edges of the seeds inside the cube,
    kept whole; their outside ends are the boundary nodes.  ``"clip"``: every edge that
    enters the cube is a fiber, cut at the faces; the cut points are the boundary nodes.
    A draw with a cube face that holds no boundary node is drawn again."""
    check_delaunay_parameters(points, margin, spacing, boundary)
    for _ in range(ANCHORING_DRAWS):
        network = _delaunay_draw(rng, points, margin, spacing, boundary)
        if len(network.fibers) and network.bare_faces() == 0:
            return network
    raise ValueError(f"no Delaunay network anchored on all six cube faces in {ANCHORING_DRAWS} draws "
                     f"(points={points}, margin={margin}, spacing={spacing}): increase margin or points")


#: Draws before delaunay_network gives up on a network anchored on every face.
ANCHORING_DRAWS = 20


def _check_ranges(generator, checks):
    """ValueError naming the first (name, value, low, high) whose value is not a number
    in [low, high]."""
    for name, value, low, high in checks:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
            raise ValueError(f"{generator} generator: {name} must be a number in [{low}, {high}], got {value!r}")


def check_growth_parameters(seeds, capture_radius, step, min_fiber_length):
    # a step of 0 would grow no tip, for ever; the upper bounds keep a network a network
    _check_ranges("growth", [("seeds", seeds, 1, 5000), ("capture_radius", capture_radius, 1e-6, 0.5),
                             ("step", step, 1e-4, 0.5), ("min_fiber_length", min_fiber_length, 0.0, 0.5)])
    if not isinstance(seeds, int):
        raise ValueError(f"growth generator: seeds must be an integer, got {seeds!r}")


def check_delaunay_parameters(points, margin, spacing, boundary):
    _check_ranges("Delaunay", [("points", points, 4.0, 1000.0), ("margin", margin, 0.0, 2.0),
                               ("spacing", spacing, 0.0, 0.5)])
    if boundary not in DELAUNAY_BOUNDARIES:
        raise ValueError(f"Delaunay generator: boundary must be one of {DELAUNAY_BOUNDARIES}, got {boundary!r}")


def _delaunay_draw(rng, points, margin, spacing, boundary) -> Network:
    from scipy.spatial import Delaunay

    inside_count = int(round(points))
    shell_count = int(round(points * ((1.0 + 2.0 * margin) ** 3 - 1.0)))
    inner = hard_core_points(rng, inside_count, -0.5, 0.5, spacing)
    shell = hard_core_points(rng, shell_count, -0.5 - margin, 0.5 + margin, spacing, existing=inner,
                             outside_unit_cube=True)
    seeds = np.concatenate([inner, shell])
    tets = Delaunay(seeds).simplices
    edges = np.unique(np.sort(np.concatenate([tets[:, [i, j]] for i in range(4) for j in range(i + 1, 4)]),
                      axis=1), axis=0)
    inside = np.all(np.abs(seeds) < 0.5, axis=1)
    if boundary == "seed":
        return clean_network(seeds, edges[np.any(inside[edges], axis=1)])
    nodes = list(seeds)
    fibers = []
    for a, b in edges:
        if inside[a] and inside[b]:
            fibers.append((a, b))
            continue
        clipped = _clip_segment(seeds[a], seeds[b])
        if clipped is None:
            continue  # the edge misses the cube
        ends = []
        for node, t in ((a, clipped[0]), (b, clipped[1])):
            if inside[node]:
                ends.append(node)
            else:
                nodes.append(seeds[a] + t * (seeds[b] - seeds[a]))
                ends.append(len(nodes) - 1)
        fibers.append(tuple(ends))
    return clean_network(np.array(nodes), np.array(fibers))


def _exit_parameter(c, d, sign):
    """Line parameter s (≥ 0 along sign·d) where c + s d leaves the cube."""
    direction = sign * d
    with np.errstate(divide="ignore"):
        t = np.where(direction > 0, (0.5 - c) / direction, np.where(direction < 0, (-0.5 - c) / direction, np.inf))
    return sign * t.min()


def growth_network(rng: np.random.Generator, seeds: int = GROWTH_DEFAULTS["seeds"],
                   capture_radius: float = GROWTH_DEFAULTS["capture_radius"],
                   step: float = GROWTH_DEFAULTS["step"],
                   min_fiber_length: float = GROWTH_DEFAULTS["min_fiber_length"]) -> Network:
    """Growth network: ``seeds`` nucleation points with random directions, both tips
    advancing ``step`` per round until they reach a face or come within
    ``capture_radius`` of another fiber (then a T-junction on that fiber)."""
    check_growth_parameters(seeds, capture_radius, step, min_fiber_length)
    centre = rng.uniform(-0.5, 0.5, (seeds, 3))
    direction = rng.standard_normal((seeds, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    extent = np.zeros((seeds, 2))  # line parameters of the (−, +) tips
    limit = np.array([[_exit_parameter(centre[i], direction[i], s) for s in (-1.0, 1.0)] for i in range(seeds)])
    active = np.ones((seeds, 2), bool)
    nodes, on_fiber, tip_node = [], [[] for _ in range(seeds)], -np.ones((seeds, 2), np.int64)
    sign = np.array([-1.0, 1.0])
    while active.any():
        fib, end = np.nonzero(active)
        s_new = extent[fib, end] + sign[end] * step
        reached = np.abs(s_new) >= np.abs(limit[fib, end])
        s_new = np.where(reached, limit[fib, end], s_new)
        tips = centre[fib] + s_new[:, None] * direction[fib]
        # distance from each moving tip to every fiber as it stood at the start of the round
        rel = tips[:, None, :] - centre[None, :, :]
        t = np.clip(np.einsum("tfk,fk->tf", rel, direction), extent[None, :, 0], extent[None, :, 1])
        closest = centre[None, :, :] + t[..., None] * direction[None, :, :]
        dist = np.linalg.norm(tips[:, None, :] - closest, axis=2)
        dist[np.arange(len(fib)), fib] = np.inf
        hit_fiber = np.argmin(dist, axis=1)
        hit = dist[np.arange(len(fib)), hit_fiber] < capture_radius
        for k in range(len(fib)):
            i, e = fib[k], end[k]
            if hit[k]:
                j = hit_fiber[k]
                nodes.append(closest[k, j])
                node = len(nodes) - 1
                on_fiber[j].append((t[k, j], node))
                extent[i, e] = s_new[k]
                tip_node[i, e] = node
                active[i, e] = False
            elif reached[k]:
                nodes.append(tips[k])
                tip_node[i, e] = len(nodes) - 1
                extent[i, e] = s_new[k]
                active[i, e] = False
            else:
                extent[i, e] = s_new[k]
    fibers = []
    for i in range(seeds):
        chain = sorted([(extent[i, 0], tip_node[i, 0]), (extent[i, 1], tip_node[i, 1])] + on_fiber[i])
        fibers.extend((a[1], b[1]) for a, b in zip(chain, chain[1:]))
    return clean_network(np.array(nodes), np.array(fibers), min_fiber_length)
