"""Discrete fiber networks (docs/model.md §3): pure numpy/numba, no DOLFINx import.

Networks live in the nondimensional cube [−0.5, 0.5]³; stresses are scaled to kPa
with the fiber volume fraction and fiber cross-section (``FiberParameters``).
"""

import os
import sys
from pathlib import Path

from fenicsfiber.provenance import source_digest


def _numba_cache_dir(here: Path = Path(__file__).parent) -> str:
    """numba's on-disk cache checks only the file that defines a function, not the files
    it calls into: after an edit of ``kernel.py`` the cached ``batch.evaluate_batch``
    would still run the old solver.  So the cache lives in a folder named by a hash of
    every source file of this package (under $XDG_CACHE_HOME or ~/.cache)."""
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return str(base / "fenicsfiber" / "numba" / source_digest(here.glob("*.py"), root=here))


_numba_cache_chosen = "NUMBA_CACHE_DIR" not in os.environ  # a user's own choice wins
if _numba_cache_chosen:
    os.environ["NUMBA_CACHE_DIR"] = _numba_cache_dir()
    if "numba" in sys.modules:  # imported already: numba reads its config at decoration
        sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]

from fenicsfiber.networks.fiber_law import FiberParameters, fiber_force, fiber_stiffness  # noqa: E402
from fenicsfiber.networks.network import Network, load_library, save_library  # noqa: E402

__all__ = ["FiberParameters", "fiber_force", "fiber_stiffness", "Network", "load_library", "save_library"]
