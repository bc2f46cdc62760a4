"""A fiber network: interior nodes in [−0.5, 0.5]³, two-node fibers, boundary nodes on
the cube faces or outside them (the outside seeds of whole Delaunay fibers).

Libraries of networks are npz files that record the generator, its parameters and
seed next to the arrays, so a library can be regenerated and checked.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

import numpy as np

BOUNDARY_TOLERANCE = 1e-9


@dataclasses.dataclass(frozen=True)
class Network:
    """Reference configuration: ``nodes`` (n, 3), ``fibers`` (m, 2) node indices,
    ``boundary`` (n,) bool — nodes on a cube face or outside the cube, moved affinely
    by F."""

    nodes: np.ndarray
    fibers: np.ndarray
    boundary: np.ndarray

    def __post_init__(self):
        nodes, fibers, boundary = (np.asarray(a) for a in (self.nodes, self.fibers, self.boundary))
        if nodes.ndim != 2 or nodes.shape[1] != 3 or not np.all(np.isfinite(nodes)):
            raise ValueError(f"network.nodes must be a finite (n, 3) array, got shape {nodes.shape}")
        if fibers.ndim != 2 or fibers.shape[1] != 2 or not np.issubdtype(fibers.dtype, np.integer):
            raise ValueError(f"network.fibers must be an integer (m, 2) array, got {fibers.dtype} {fibers.shape}")
        if fibers.size and (fibers.min() < 0 or fibers.max() >= len(nodes)):
            raise ValueError("network.fibers must index existing nodes")
        if boundary.shape != (len(nodes),) or boundary.dtype != bool:
            raise ValueError(f"network.boundary must be a bool array of shape ({len(nodes)},)")
        if np.any(np.abs(nodes[~boundary]) > 0.5 + BOUNDARY_TOLERANCE):
            raise ValueError("network.nodes: interior nodes must lie in the cube [-0.5, 0.5]^3")
        if boundary.any() and np.any(np.abs(nodes[boundary]).max(axis=1) < 0.5 - BOUNDARY_TOLERANCE):
            raise ValueError("network.nodes: boundary nodes must lie on a face of the cube [-0.5, 0.5]^3 or outside it")
        lengths = np.linalg.norm(nodes[fibers[:, 1]] - nodes[fibers[:, 0]], axis=1)
        if np.any(lengths <= 0.0):
            raise ValueError("network.fibers must have positive length")

    @property
    def lengths(self) -> np.ndarray:
        return np.linalg.norm(self.nodes[self.fibers[:, 1]] - self.nodes[self.fibers[:, 0]], axis=1)

    @property
    def total_length(self) -> float:
        return float(self.lengths.sum())

    @property
    def interior(self) -> np.ndarray:
        return np.nonzero(~self.boundary)[0]

    def bare_faces(self) -> int:
        """Cube faces with no boundary node on them or beyond them: the network is not
        anchored there, so F reaches it only through the other faces."""
        b = self.nodes[self.boundary]
        return sum(not np.any(side * b[:, axis] >= 0.5 - BOUNDARY_TOLERANCE)
                   for axis in range(3) for side in (-1.0, 1.0))

    def connectivity(self) -> np.ndarray:
        """Fibers meeting at each interior crosslink."""
        degree = np.bincount(self.fibers.ravel(), minlength=len(self.nodes))
        return degree[~self.boundary]


class CorruptLibrary(ValueError):
    """A library file whose arrays do not match the checksum its metadata holds."""


def arrays_digest(arrays: dict) -> str:
    """sha256 over the arrays' names, dtypes, shapes and bytes (in name order)."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        value = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}:{value.dtype.str}:{value.shape};".encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def save_library(path: str | Path, networks: list[Network], generator: str, parameters: dict, seed: int) -> Path:
    """Write a library (npz) with its provenance and the checksum of its arrays; written
    to a temporary name first."""
    path = Path(path)
    arrays = {}
    for i, net in enumerate(networks):
        arrays[f"nodes_{i}"], arrays[f"fibers_{i}"], arrays[f"boundary_{i}"] = net.nodes, net.fibers, net.boundary
    meta = {"generator": generator, "parameters": parameters, "seed": seed, "count": len(networks),
            "sha256": arrays_digest(arrays)}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp.npz")  # per writer: jobs may share a cache
    try:
        np.savez_compressed(tmp, metadata=np.array(json.dumps(meta)), **arrays)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)  # nothing half-written is left (after a failed replace too)
    return path


def load_library(path: str | Path) -> tuple[list[Network], dict]:
    """(networks, metadata) from a library file; CorruptLibrary where its arrays do not
    match the checksum in its metadata (libraries written before it had none)."""
    with np.load(Path(path)) as data:
        meta = json.loads(str(data["metadata"]))
        arrays = {name: data[name] for name in data.files if name != "metadata"}
    if "sha256" in meta and arrays_digest(arrays) != meta["sha256"]:
        raise CorruptLibrary("its arrays do not match the checksum in its metadata")
    networks = [Network(arrays[f"nodes_{i}"], arrays[f"fibers_{i}"], arrays[f"boundary_{i}"])
                for i in range(meta["count"])]
    return networks, meta
