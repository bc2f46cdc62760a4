"""What produced a result: the resolved scene (numbers normalised) and the code version.

A saved run or a cached network library is reused only when both match exactly, so an
edit of the solver, or ``B = 3`` against ``B = 3.0`` (the same physics), can neither
feed stale results forward nor force a needless rerun.  Standard library only.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import sys
from importlib import metadata
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent


def source_digest(files, root: Path = PACKAGE.parent) -> str:
    """sha256 (16 hex digits) over the names (relative to ``root``) and bytes of
    ``files``, in sorted order."""
    digest = hashlib.sha256()
    for path in sorted(Path(p) for p in files):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


@functools.cache
def code_version() -> dict:
    """The package version and a digest of every source file of the package, read once
    per process (the code running is the code imported, whatever is edited later)."""
    try:
        version = metadata.version("fenicsfiber")
    except metadata.PackageNotFoundError:
        version = "unknown"
    return {"package": version, "sources": source_digest(PACKAGE.rglob("*.py"))}


def normalised(value):
    """Plain JSON data with every number a float (1 and 1.0 are the same physics),
    dataclasses as dicts, tuples as lists, paths as strings."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: normalised(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): normalised(v) for k, v in sorted(value.items())}
    if isinstance(value, (list, tuple)):
        return [normalised(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot normalise {type(value).__name__} for a fingerprint")


def fingerprint(data) -> str:
    """sha256 (16 hex digits) of normalised ``data`` with the code version."""
    text = json.dumps({"data": normalised(data), "code": code_version()}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_record(scene_data, comm_size: int) -> dict:
    """Provenance stored beside every result: resolved scene, code, command line, ranks."""
    return {"scene_resolved": normalised(scene_data), "code_version": code_version(),
            "command_line": list(sys.argv), "ranks": comm_size}
