"""Which library network sits at each Gauss point (``network.placement``): pure numpy.

A hash of the placement seed and either (``"cell"``, the default and every earlier
run's rule) the cell's original (input) index and the point's index in it, or
(``"position"``) the point's position.  Neither depends on the partition; "position"
does not depend on the mesh elsewhere either (the tensor and local layouts share their
refined patch and, so, its networks; under "cell" the other layout's numbering is
another draw).
"""

from __future__ import annotations

import numpy as np

#: The rules for which library network sits at a Gauss point.
PLACEMENTS = ("cell", "position")

#: Gauss point coordinates are rounded to this (µm) before hashing: far above the round-off
#: of two meshes' node coordinates built along different extrusions (~1e-14 µm), far below
#: any element size.
PLACEMENT_RESOLUTION = 1e-6


def network_assignment(placement: str, original_cells: np.ndarray, points_per_cell: int, library_size: int,
                       seed: int = 0, positions: np.ndarray | None = None) -> np.ndarray:
    """Library index of the network at each Gauss point, in (cell, point) order;
    ``positions`` ((cells · points_per_cell, 3) µm) only for the "position" rule."""
    count = len(original_cells) * points_per_cell
    key = np.full(count, np.uint64(seed * 0x9E3779B97F4A7C15 % 2**64))
    if placement == "cell":
        cell = np.repeat(np.asarray(original_cells, np.uint64), points_per_cell)
        index = np.tile(np.arange(points_per_cell, dtype=np.uint64), len(original_cells))
        return (_mix(key ^ (cell * np.uint64(points_per_cell) + index)) % np.uint64(library_size)).astype(np.int64)
    if placement != "position":
        raise ValueError(f"network placement must be one of {PLACEMENTS}, got {placement!r}")
    grid = np.round(np.asarray(positions, float).reshape(count, 3) / PLACEMENT_RESOLUTION).astype(np.int64)
    for axis in range(3):
        key = _mix(key ^ grid[:, axis].astype(np.uint64))
    return (key % np.uint64(library_size)).astype(np.int64)


def _mix(key: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: a well-mixed, deterministic hash of uint64 keys."""
    with np.errstate(over="ignore"):
        key = (key ^ (key >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        key = (key ^ (key >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return key ^ (key >> np.uint64(31))
