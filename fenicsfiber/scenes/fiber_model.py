"""Fiber-model scene sections and their network libraries (generated on demand, cached).

A scene with ``model = "growth" | "delaunay"`` has ``[material]`` the neo-Hookean
matrix term (type = "neo_hookean"), ``[fibers]`` Ef·Af (nN), B, volume_fraction and
fiber_radius (µm), and optionally ``[network]`` (library count and seed, placement
seed, ``[network.solver]`` tolerances, ``[network.generator]`` parameters).
Libraries are cached under $FENICSFIBER_CACHE (default ~/.cache/fenicsfiber) by a
hash of their type, count, seed and generator parameters (defaults included).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
from pathlib import Path

from fenicsfiber.errors import SceneError
from fenicsfiber.provenance import PACKAGE, code_digest
from fenicsfiber.validation import require_choice, require_int

FIBER_MODELS = {"growth", "delaunay"}
#: [network] parallel: how a traction run's networks and macro problem share the ranks
PARALLEL = ("partition", "round_robin")

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class NetworkSpec:
    count: int = 50
    seed: int = 2016
    placement_seed: int = 0
    placement: str = "cell"  # or "position" (networks/placement.py)
    # "round_robin": the macro problem on rank 0 alone, every rank solves every size-th Gauss
    # point's network (coupling/network_sharing.py): the same numbers on any rank count, bit
    # for bit; "partition": each rank assembles its part of the mesh and solves its cells'
    # networks, the layout that scales to many ranks (the serial macro problem does not)
    parallel: str = "round_robin"
    solver: dict = dataclasses.field(default_factory=dict)
    generator: dict = dataclasses.field(default_factory=dict)
    # the boundary term of volume averaging in the macro balance, div σ = Q (docs/model.md
    # §3); a preset decides where the scene does not
    boundary_term: bool = False

    def __post_init__(self):
        require_int("network.count", self.count)
        require_int("network.seed", self.seed, minimum=0)
        require_int("network.placement_seed", self.placement_seed, minimum=0)
        from fenicsfiber.networks.placement import PLACEMENTS

        require_choice("network.placement", self.placement, PLACEMENTS)
        require_choice("network.parallel", self.parallel, PARALLEL)
        if not isinstance(self.boundary_term, bool):
            raise SceneError(f"network.boundary_term must be true or false, got {self.boundary_term!r}")
        if not isinstance(self.solver, dict) or not isinstance(self.generator, dict):
            raise SceneError("network.solver and network.generator must be tables")


def parse_fiber_sections(model: str, raw: dict):
    """(FiberParameters, NetworkSpec) for a fiber model, (None, None) for the continuum
    (which imports nothing of the network kernel)."""
    if model not in FIBER_MODELS:
        present = [k for k in ("fibers", "network") if k in raw]
        if present:
            raise SceneError(f"[{present[0]}] is only for model = 'growth' or 'delaunay'")
        return None, None
    from fenicsfiber.networks.fiber_law import FiberParameters
    from fenicsfiber.networks.library import generator_parameters
    from fenicsfiber.networks.model import SolverOptions
    if not isinstance(raw.get("fibers"), dict):
        raise SceneError(f"missing section [fibers] (EfAf, B, volume_fraction, fiber_radius) for model {model!r}")
    fibers_raw = dict(raw["fibers"])
    allowed = {f.name for f in dataclasses.fields(FiberParameters)}
    if set(fibers_raw) - allowed or allowed - set(fibers_raw):
        raise SceneError(f"fibers: needs exactly {sorted(allowed)}, got {sorted(fibers_raw)}")
    fibers = FiberParameters(**fibers_raw)
    network_raw = dict(raw.get("network", {}))
    allowed = {f.name for f in dataclasses.fields(NetworkSpec)}
    if set(network_raw) - allowed:
        raise SceneError(f"network: unknown key(s) {sorted(set(network_raw) - allowed)}; allowed: {sorted(allowed)}")
    spec = NetworkSpec(**network_raw)
    try:
        SolverOptions(**spec.solver)
    except TypeError as err:
        raise SceneError(f"network.solver: {err}") from None
    except ValueError as err:
        raise SceneError(str(err)) from None
    try:
        generator = generator_parameters(model, spec.generator)
    except SceneError as err:
        raise SceneError(f"network.generator: {err}") from None
    # the defaults are spelled out, so that the library cache key and the scene
    # fingerprint change when a default does (else a cached library or a saved run
    # from the old defaults would be reused)
    return fibers, dataclasses.replace(spec, solver=dataclasses.asdict(SolverOptions(**spec.solver)),
                                       generator=generator)


def cache_dir() -> Path:
    return Path(os.environ.get("FENICSFIBER_CACHE", Path.home() / ".cache" / "fenicsfiber"))


def cached_library(kind: str, spec: NetworkSpec, comm):
    """The scene's library: generated on rank 0 if not cached, then loaded everywhere."""
    from fenicsfiber.networks.library import generate_library
    from fenicsfiber.networks.model import CompiledLibrary
    from fenicsfiber.networks.network import load_library

    # the generators' own code is part of the key: an edited generator makes new networks
    generator_code = code_digest(PACKAGE / "networks" / name
                                   for name in ("generators.py", "library.py", "network.py"))
    key = json.dumps({"type": kind, "count": spec.count, "seed": spec.seed, "generator": spec.generator,
                      "code": generator_code}, sort_keys=True)
    path = cache_dir() / "networks" / f"{kind}-{hashlib.sha1(key.encode()).hexdigest()[:16]}.npz"
    error = networks = None
    if comm.rank == 0:
        try:
            networks = _valid_cached(path)
            if networks is None:
                generate_library(kind, spec.count, spec.seed, path, **spec.generator)
        except (SceneError, OSError) as err:  # told to every rank, which would else wait for ever
            error = (type(err), str(err))
    error = comm.bcast(error, root=0)
    if error is not None:
        kind_, message = error
        raise (SceneError if kind_ is SceneError else OSError)(f"network library {path}: {message}")
    if networks is None:
        networks, _ = load_library(path)
    return CompiledLibrary(networks)


def _valid_cached(path: Path):
    """The networks of the cached library file, or None where there is none or it is
    corrupt (truncated, emptied, other arrays, no checksum): then it is removed, with a
    warning, to be generated again."""
    from fenicsfiber.networks.library import read_library

    if not path.exists():
        return None
    try:
        networks, meta = read_library(path)
        if "sha256" not in meta:
            raise SceneError(f"{path} has no checksum")
        return networks
    except SceneError as err:
        _log.warning("network library cache: %s; generating it again", err)
        path.unlink(missing_ok=True)
        return None


def network_material(scene, domain, service=None):
    """NetworkStress for the scene's fiber model on ``domain`` (its networks solved by
    ``service``'s ranks where given: ``network.parallel = "round_robin"``)."""
    from fenicsfiber.coupling import NetworkStress
    from fenicsfiber.networks.model import SolverOptions

    library = cached_library(scene.model, scene.network, domain.comm)
    return NetworkStress(domain, library, scene.fibers, scene.material, SolverOptions(**scene.network.solver),
                         seed=scene.network.placement_seed, placement=scene.network.placement, service=service,
                         boundary_term=scene.network.boundary_term)
