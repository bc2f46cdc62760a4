"""Symbolic analysis of a network's interior stiffness, computed once per library network.

Interior nodes are ordered by minimum degree on the node graph (eliminating a node
joins its neighbours), which also gives the fill pattern of the Cholesky factor.
Each node owns three consecutive scalar dofs.  The factor is stored column by
column (lower triangle, diagonal first, rows ascending), with the row lists a
left-looking factorisation needs, and for every fiber the 36 positions its 3×3
stiffness blocks add into.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class Pattern:
    node_dof: np.ndarray  # (nodes,) first dof of each interior node in elimination order, −1 on the boundary
    colptr: np.ndarray  # (ndof + 1,)
    rowidx: np.ndarray  # (nnz,)
    rowptr: np.ndarray  # (ndof + 1,) row lists: columns k < j with L[j, k] ≠ 0
    rowcol: np.ndarray
    rowoff: np.ndarray  # position of L[j, k] in column k
    fiber_map: np.ndarray  # (fibers, 36) value positions of the blocks (pp, qq, pq, qp), −1 if none

    @property
    def ndof(self) -> int:
        return len(self.colptr) - 1


def minimum_degree_order(n: int, edges: np.ndarray) -> tuple[list[int], list[set]]:
    """Elimination order of ``n`` nodes and, per eliminated node, its later neighbours."""
    adjacency = [set() for _ in range(n)]
    for a, b in edges:
        adjacency[a].add(b)
        adjacency[b].add(a)
    remaining = set(range(n))
    order, later = [], []
    while remaining:
        v = min(remaining, key=lambda u: (len(adjacency[u]), u))
        neighbours = adjacency[v]
        for a in neighbours:
            adjacency[a] |= neighbours
            adjacency[a].discard(a)
            adjacency[a].discard(v)
        order.append(v)
        later.append(set(neighbours))
        remaining.discard(v)
        adjacency[v] = set()
    return order, later


def analyse(network) -> Pattern:
    interior = network.interior
    local = -np.ones(len(network.nodes), np.int64)
    local[interior] = np.arange(len(interior))
    f = network.fibers
    both = (local[f[:, 0]] >= 0) & (local[f[:, 1]] >= 0)
    order, later = minimum_degree_order(len(interior), local[f[both]])
    position = np.empty(len(interior), np.int64)
    position[order] = np.arange(len(order))

    columns = []
    for rank, v in enumerate(order):
        others = sorted(3 * position[u] + c for u in later[rank] for c in range(3))
        for c in range(3):
            columns.append([3 * rank + c2 for c2 in range(c, 3)] + others)
    colptr = np.zeros(len(columns) + 1, np.int64)
    colptr[1:] = np.cumsum([len(c) for c in columns])
    rowidx = np.array([r for c in columns for r in c], np.int64)
    where = {}
    rows = [[] for _ in columns]
    for j, col in enumerate(columns):
        for offset, r in enumerate(col):
            where[(r, j)] = colptr[j] + offset
            if r > j:
                rows[r].append((j, colptr[j] + offset))
    rowptr = np.zeros(len(columns) + 1, np.int64)
    rowptr[1:] = np.cumsum([len(r) for r in rows])
    rowcol = np.array([k for r in rows for k, _ in r], np.int64)
    rowoff = np.array([o for r in rows for _, o in r], np.int64)

    node_dof = -np.ones(len(network.nodes), np.int64)
    node_dof[interior] = 3 * position
    fiber_map = -np.ones((len(f), 36), np.int64)
    for i, (p, q) in enumerate(f):
        for block, (a, b) in enumerate(((p, p), (q, q), (p, q), (q, p))):
            if node_dof[a] < 0 or node_dof[b] < 0:
                continue
            for r in range(3):
                for c in range(3):
                    row, col = node_dof[a] + r, node_dof[b] + c
                    if row >= col:
                        fiber_map[i, 9 * block + 3 * r + c] = where[(row, col)]
    return Pattern(node_dof, colptr, rowidx, rowptr, rowcol, rowoff, fiber_map)
