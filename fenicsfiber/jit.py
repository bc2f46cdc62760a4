"""Compiling forms and expressions so that a killed compile never breaks a later run.

FFCx claims a module by creating ``<cache>/libffcx_*.c`` and marks it done with
``<name>.c.cached``; another process that finds the ``.c`` waits for the marker for
DOLFINx's ``timeout`` option (10 s by default) and then fails.  A compile killed
midway (Ctrl-C, a scheduler's SIGTERM, SIGKILL) leaves the ``.c`` without its marker,
and every later run that needs that module failed after that wait.

Here every compile of the package goes through :func:`form` and :func:`expression`:

- rank 0 of the object's communicator compiles holding an exclusive ``flock`` on
  ``<cache>/fenicsfiber-jit.lock``: fenicsfiber processes sharing a cache compile one
  at a time, and the kernel releases the lock of a process that dies, so nobody waits
  on a dead compile;
- the lock file names the holder (pid, host, start time) while it compiles and is
  emptied when it is done; the next holder that finds a name there knows that
  compile was killed, and clears the ``.c`` files without a marker that appeared
  since it started (with a warning);
- a ``.c`` without a marker older than ``JIT_TIMEOUT_S`` is stale whoever made it;
- a compile interrupted by an exception (Ctrl-C included) removes what it claimed;
- DOLFINx's wait for another process's compile is ``JIT_TIMEOUT_S``, which is several
  times the slowest compile measured here (docs: where the caches live).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import socket
import time
from pathlib import Path

_log = logging.getLogger(__name__)

#: Seconds a compile may wait for another process's compile of the same module.  The
#: slowest compile of the package measured on the 2-core machines: 4.35 s (the Yeoh
#: Jacobian; a fiber model's Jacobian 3.3 s), on an otherwise idle machine.
JIT_TIMEOUT_S = 120
LOCK_NAME = "fenicsfiber-jit.lock"


def cache_dir() -> Path:
    """The FFCx/DOLFINx module cache (``$XDG_CACHE_HOME/fenics``, default ``~/.cache/fenics``)."""
    from dolfinx import jit

    return Path(jit.get_options()["cache_dir"])


def _unfinished(cache: Path) -> dict[Path, float]:
    """The cache's claimed modules without a done marker, with their modification times."""
    out = {}
    for c_file in cache.glob("libffcx_*.c"):
        if not c_file.with_suffix(".c.cached").exists():
            with contextlib.suppress(FileNotFoundError):
                out[c_file] = c_file.stat().st_mtime
    return out


def _clear(paths, why: str) -> None:
    for path in paths:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
            _log.warning("removed %s from the form cache: %s", path, why)


@contextlib.contextmanager
def compile_lock(cache: Path | None = None):
    """Hold the cache's compile lock (blocking), clear what dead compiles left behind,
    and remove what this block claimed if it ends in an exception."""
    cache = cache_dir() if cache is None else Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    with open(cache / LOCK_NAME, "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            lock.seek(0)
            holder = lock.read().strip()
            now = time.time()
            unfinished = _unfinished(cache)  # one scan of the cache per compile
            killed = set()
            if holder:  # its holder died while compiling (a live one would still hold the lock)
                try:
                    started = float(json.loads(holder)["started"])
                except (ValueError, KeyError, TypeError):
                    started = 0.0
                killed = {p for p, t in unfinished.items() if t >= started - 1.0}
                _clear(killed, f"a compile killed midway ({holder})")
            stale = {p for p, t in unfinished.items() if now - t > JIT_TIMEOUT_S} - killed
            _clear(stale, f"unfinished for over {JIT_TIMEOUT_S} s")
            before = set(unfinished) - killed - stale
            lock.seek(0)
            lock.truncate()
            lock.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": now}))
            lock.flush()
            try:
                yield
                _log.debug("form cache: compiled or loaded in %.2f s", time.time() - now)
            except BaseException:
                _clear(set(_unfinished(cache)) - before, "its compile was interrupted")
                raise
            finally:
                lock.seek(0)
                lock.truncate()
                lock.flush()
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _options(jit_options):
    return {"timeout": JIT_TIMEOUT_S, **(jit_options or {})}


def _compiling(comm, options):
    return compile_lock(options.get("cache_dir")) if comm.rank == 0 else contextlib.nullcontext()


def form(ufl_form, **kwargs):
    """``dolfinx.fem.form`` under the compile lock (collective over the form's mesh)."""
    from dolfinx import fem

    comm = ufl_form.ufl_domain().ufl_cargo().comm
    options = _options(kwargs.pop("jit_options", None))
    with _compiling(comm, options):
        return fem.form(ufl_form, jit_options=options, **kwargs)


def expression(ufl_expression, points, **kwargs):
    """``dolfinx.fem.Expression`` under the compile lock (collective over its mesh)."""
    import ufl
    from dolfinx import fem

    comm = kwargs.get("comm") or ufl.domain.extract_unique_domain(ufl_expression).ufl_cargo().comm
    options = _options(kwargs.pop("jit_options", None))
    with _compiling(comm, options):
        return fem.Expression(ufl_expression, points, jit_options=options, **kwargs)
