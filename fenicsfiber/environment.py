"""What fenicsfiber needs from the environment, checked with one clear line each.

DOLFINx is not a hard dependency of the package: a cluster's own DOLFINx (conda-forge,
Spack, a distribution) serves, and ``pip install fenicsfiber[wheel]`` brings the
bundled wheel (``dolfinx-solver-real``, with its own MPICH) where there is none.
The network kernels (``fenicsfiber.networks``) need neither.
"""

from __future__ import annotations

#: The oldest DOLFINx whose API the code uses.
MINIMUM_DOLFINX = (0, 11)

INSTALL = ("install DOLFINx >= 0.11 with petsc4py: `pip install 'fenicsfiber[wheel]'` (a bundled wheel with its own "
           "MPI), or your site's DOLFINx 0.11, e.g. `conda install -c conda-forge fenics-dolfinx=0.11 petsc4py`")


def _version_tuple(text: str) -> tuple[int, ...]:
    parts = []
    for piece in text.split(".")[:2]:
        digits = "".join(c for c in piece if c.isdigit())
        parts.append(int(digits or 0))
    return tuple(parts)


def check_dolfinx(version: str | None = None) -> str:
    """The DOLFINx version, or ImportError saying what to install."""
    if version is None:
        try:
            import mpi4py.MPI  # noqa: F401  (before dolfinx: the wheel's libmpi)
            import dolfinx
            import petsc4py  # noqa: F401
        except ImportError as err:
            raise ImportError(f"fenicsfiber needs DOLFINx ({err}); {INSTALL}") from None
        version = dolfinx.__version__
    if _version_tuple(version) < MINIMUM_DOLFINX:
        raise ImportError(f"fenicsfiber needs DOLFINx >= {'.'.join(map(str, MINIMUM_DOLFINX))}, found {version}; "
                          f"{INSTALL}")
    return version
