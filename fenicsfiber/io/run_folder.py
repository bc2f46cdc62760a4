"""Result folders that are replaced whole or not at all.

A run writes into a staging sibling ``<folder>.partial`` and, only once it finished,
swaps it in for ``<folder>``; a run that fails keeps its staging folder as
``<folder>.failed`` (with ``status.json`` saying why) and leaves ``<folder>`` — the
last good results — untouched; a run killed outright leaves ``<folder>.partial``,
which the next run of the same folder clears.  So a folder never mixes two runs.

Every file-system step is done by rank 0 and its outcome broadcast, so an error
(an output directory that cannot be written) reaches every rank at the same point
instead of leaving the others waiting in a collective call.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from fenicsfiber.errors import SceneError, Terminated
from fenicsfiber.io.tables import write_json


def collective(comm, action, *args):
    """``action(*args)`` on rank 0; its OSError, if any, is raised on every rank."""
    error = None
    if comm.rank == 0:
        try:
            action(*args)
        except OSError as err:
            error = (err.errno, err.strerror or str(err), str(err.filename or ""))
    error = comm.bcast(error, root=0)
    if error is not None:
        raise OSError(*error)


def folder_name(name: str, thickness: float | None = None) -> str:
    """The result folder of scene ``name`` (at ``thickness`` µm): ``<name>_h<thickness>``."""
    return name if thickness is None else f"{name}_h{thickness:g}"


def check_distinct_folders(name: str, thicknesses) -> None:
    """Refuse thicknesses that would write into one folder (10 and 10.0000001 µm are
    both ``_h10``): the second run would replace the first one's results."""
    seen = {}
    for h in thicknesses:
        folder = folder_name(name, h)
        if folder in seen:
            raise SceneError(f"thicknesses {seen[folder]:.10g} and {h:.10g} µm map to one result folder "
                             f"{folder!r}; give thicknesses that differ in their first 6 significant digits")
        seen[folder] = h


def replace_folder(src: Path, dst: Path) -> None:
    """Move ``src`` to ``dst``, the old ``dst`` out of the way first (two renames; an old
    ``dst`` is deleted only once ``src`` is in place)."""
    old = dst.with_name(dst.name + ".replaced")
    shutil.rmtree(old, ignore_errors=True)
    if dst.exists():
        os.replace(dst, old)
    os.replace(src, dst)
    shutil.rmtree(old, ignore_errors=True)


def failure_message(kind: type, error: BaseException | None) -> str:
    """What a failed run's ``status.json`` says of the exception that ended it."""
    if issubclass(kind, Terminated):
        return "terminated (SIGTERM); the last checkpoint, if any, is kept"
    if issubclass(kind, KeyboardInterrupt):
        return "interrupted (Ctrl-C); the last checkpoint, if any, is kept"
    return f"{kind.__name__}: {error}"


class RunFolder:
    """``with RunFolder(final, comm) as path:`` write into ``path``; kept as ``final`` only
    when the block ends without an exception.  Collective on entry and on success.
    ``keep_failed = False`` drops the staging folder of a failed block instead of
    keeping it as ``<final>.failed`` (a checkpoint that was not finished is worth nothing)."""

    def __init__(self, final: Path, comm, keep_failed: bool = True):
        self.final, self.comm, self.keep_failed = Path(final), comm, keep_failed
        self.path = self.final.with_name(self.final.name + ".partial")
        self.failed = self.final.with_name(self.final.name + ".failed")

    def __enter__(self) -> Path:
        def stage():
            shutil.rmtree(self.path, ignore_errors=True)  # a killed run's leftovers
            self.path.mkdir(parents=True)
            probe = self.path / ".writable"  # mkdir can succeed where files cannot be written
            probe.write_text("")
            probe.unlink()

        collective(self.comm, stage)
        return self.path

    def __exit__(self, kind, error, traceback) -> bool:
        if kind is None:
            self.comm.barrier()  # every rank's files (XDMF) are closed

            def commit():
                shutil.rmtree(self.failed, ignore_errors=True)
                replace_folder(self.path, self.final)

            collective(self.comm, commit)
            return False
        # no collective call here: the other ranks may not have failed
        if self.comm.rank == 0 and self.path.exists() and not self.keep_failed:
            shutil.rmtree(self.path, ignore_errors=True)
        elif self.comm.rank == 0 and self.path.exists():
            try:
                status = self.path / "status.json"
                if not status.exists():
                    write_json(status, {"converged": False, "message": failure_message(kind, error)})
                replace_folder(self.path, self.failed)
            except OSError:
                pass  # the original error is what the user must see
        return False
