"""What produced a result: the resolved scene (numbers normalised) and the code version.

A saved run or a cached network library is reused only when both match exactly, so an
edit of the solver, or ``B = 3`` against ``B = 3.0`` (the same physics), can neither
feed stale results forward nor force a needless rerun.  Standard library only.

The code version covers what can change a result: every module of the package but
those that only present results or run the command line (``PRESENTATION``: the report,
pictures, the CLI, the compile cache's housekeeping), each as its code without comments
and docstrings (``ast``).  So an edit of the report, a picture, a help text or a
docstring keeps saved runs reusable, and any edit of the physics or numerics does not.
"""

from __future__ import annotations

import ast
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


#: Modules (relative to the package) that cannot change a result: left out of the code version.
PRESENTATION = ("cli.py", "environment.py", "jit.py", "io/pictures.py", "io/report_figures.py",
                "scenes/report.py")


def _without_docstrings(source: str) -> str:
    """The module's code as ``ast`` reads it, docstrings removed: comments, blank lines,
    layout and docstrings do not change it."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                node.body = body[1:] or [ast.Pass()]
    return ast.unparse(tree)


def code_digest(files, root: Path = PACKAGE.parent) -> str:
    """sha256 (16 hex digits) over the names (relative to ``root``) and the code of the
    Python ``files`` without comments and docstrings, in sorted order."""
    digest = hashlib.sha256()
    for path in sorted(Path(p) for p in files):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0"
                      + _without_docstrings(path.read_text()).encode())
    return digest.hexdigest()[:16]


def result_sources(package: Path = PACKAGE) -> list[Path]:
    """The package's modules that can change a result (all but ``PRESENTATION``)."""
    return [path for path in package.rglob("*.py")
            if path.relative_to(package).as_posix() not in PRESENTATION]


@functools.cache
def code_version() -> dict:
    """The package version and the digest of the modules that can change a result,
    read once per process (the code running is the code imported, whatever is edited
    later)."""
    try:
        version = metadata.version("fenicsfiber")
    except metadata.PackageNotFoundError:
        version = "unknown"
    return {"package": version, "sources": code_digest(result_sources())}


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
