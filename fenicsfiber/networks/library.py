"""Network libraries: generate (seeded, reproducible), summarise against the paper's table."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fenicsfiber.errors import SceneError
from fenicsfiber.networks.generators import (
    DELAUNAY_DEFAULTS,
    GROWTH_DEFAULTS,
    check_delaunay_parameters,
    check_growth_parameters,
    delaunay_network,
    growth_network,
)
from fenicsfiber.networks.measures import orientation_tensor
from fenicsfiber.networks.network import CorruptLibrary, Network, load_library, save_library
from fenicsfiber.validation import require_int

#: kind → (generator, its default parameters, their check)
GENERATORS = {"growth": (growth_network, GROWTH_DEFAULTS, check_growth_parameters),
              "delaunay": (delaunay_network, DELAUNAY_DEFAULTS, check_delaunay_parameters)}

#: docs/model.md §3 table: (mean, SD) per property.
PAPER_STATISTICS = {
    "growth": {"fibers": (338, 30), "fiber_length": (0.28, 0.23), "total_length": (94.79, 7.21),
               "connectivity": (3.0, 0.0), "eigenvalues": ((0.29, 0.33, 0.38), (0.02, 0.01, 0.02))},
    "delaunay": {"fibers": (470, 9), "fiber_length": (0.38, 0.16), "total_length": (178.35, 6.49),
                 "connectivity": (13.26, 3.75), "eigenvalues": ((0.31, 0.33, 0.36), (0.01, 0.01, 0.01))},
}


def generate(kind: str, count: int, seed: int, **parameters) -> tuple[list[Network], dict]:
    """``count`` networks of type ``kind`` from ``seed``; returns (networks, parameters used)."""
    if kind not in GENERATORS:
        raise SceneError(f"network type must be one of {sorted(GENERATORS)}, got {kind!r}")
    require_int("network count", count)
    require_int("network seed", seed, minimum=0)
    generator = GENERATORS[kind][0]
    used = generator_parameters(kind, parameters)
    rng = np.random.default_rng(seed)
    try:
        return [generator(rng, **used) for _ in range(count)], used
    except ValueError as err:  # a parameter out of range, or no anchored draw
        raise SceneError(str(err)) from err


def generator_parameters(kind: str, parameters: dict) -> dict:
    """The defaults of generator ``kind`` updated by ``parameters``, checked (SceneError
    naming the parameter and its allowed range)."""
    _, defaults, check = GENERATORS[kind]
    unknown = set(parameters) - set(defaults)
    if unknown:
        raise SceneError(f"unknown {kind} generator parameter(s) {sorted(unknown)}; allowed: {sorted(defaults)}")
    used = {**defaults, **parameters}
    try:
        check(**used)
    except ValueError as err:
        raise SceneError(str(err)) from None
    return used


def generate_library(kind: str, count: int, seed: int, path: str | Path, **parameters) -> Path:
    if Path(path).is_dir():
        raise SceneError(f"library output {path} is a directory; give a file name (e.g. {Path(path) / 'library.npz'})")
    networks, used = generate(kind, count, seed, **parameters)
    return save_library(path, networks, kind, used, seed)


def read_library(path: str | Path) -> tuple[list[Network], dict]:
    """(networks, metadata) of a library file, or a SceneError saying what the file is not."""
    import zipfile

    path = Path(path)
    if not path.exists():
        raise SceneError(f"library file {path} does not exist")
    if path.is_dir():
        raise SceneError(f"library file {path} is a directory, not a network library (.npz)")
    try:
        return load_library(path)
    except CorruptLibrary as err:
        raise SceneError(f"{path} is corrupt: {err}") from None
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as err:
        raise SceneError(f"{path} is not a network library (an .npz written by `fenicsfiber networks "
                         f"generate`; reading it: {type(err).__name__}: {err})") from None
    except KeyError as err:
        raise SceneError(f"{path} is an .npz but not a fenicsfiber network library (no {err})") from None


def statistics(networks: list[Network]) -> dict:
    """The paper's statistics table for a library: (mean, SD) of fibers per network,
    fiber length, total length, interior connectivity and sorted Ω eigenvalues; and the
    fraction of networks with a cube face that holds no boundary node (not in the
    paper's table: such a network is not anchored on that face)."""
    fibers = np.array([len(n.fibers) for n in networks])
    lengths = np.concatenate([n.lengths for n in networks])
    totals = np.array([n.total_length for n in networks])
    connectivity = np.concatenate([n.connectivity() for n in networks])
    eig = np.array([np.linalg.eigvalsh(orientation_tensor(n.nodes, n.fibers)) for n in networks])
    pair = lambda a: (float(np.mean(a)), float(np.std(a)))
    return {
        "networks": len(networks), "fibers": pair(fibers), "fiber_length": pair(lengths),
        "total_length": pair(totals), "connectivity": pair(connectivity),
        "eigenvalues": (tuple(eig.mean(axis=0).tolist()), tuple(eig.std(axis=0).tolist())),
        "bare_face_fraction": float(np.mean([n.bare_faces() > 0 for n in networks])),
    }


def statistics_table(stats: dict, kind: str | None) -> str:
    from fenicsfiber.io.tables import format_table

    ref = PAPER_STATISTICS.get(kind, {})
    rows = []
    for key in ("fibers", "fiber_length", "total_length", "connectivity"):
        paper = ref.get(key, (None, None))
        rows.append([key, stats[key][0], stats[key][1], paper[0], paper[1]])
    for i in range(3):
        paper = ref.get("eigenvalues", ((None,) * 3, (None,) * 3))
        rows.append([f"eigenvalue {i + 1}", stats["eigenvalues"][0][i], stats["eigenvalues"][1][i],
                     paper[0][i], paper[1][i]])
    rows.append(["networks with a bare face", stats["bare_face_fraction"], None, None, None])
    return format_table(["property", "mean", "SD", "paper mean", "paper SD"], rows)


def library_statistics(path: str | Path) -> tuple[dict, dict]:
    networks, meta = read_library(path)
    return statistics(networks), meta
