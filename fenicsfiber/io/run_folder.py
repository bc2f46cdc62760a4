"""Result folders that are replaced whole or not at all.

A run writes into a staging sibling ``<folder>.partial`` and, only once it finished,
swaps it in for ``<folder>``; a run that fails keeps its staging folder as
``<folder>.failed`` (with ``status.json`` saying why) and leaves ``<folder>`` — the
last good results — untouched; a run killed outright leaves ``<folder>.partial``,
which the next run of the same folder clears.  So a folder never mixes two runs.

One run at a time writes a folder: ``<folder>.lock`` (host, pid, start, command), taken
before anything is written and removed on every exit, makes a second run into it
exit 2 naming the first; a lock whose process is gone (same host) is stale: removed,
with a warning.  A run killed between the two renames that swap its results in
leaves ``<folder>.replaced`` and no ``<folder>``; the next run of the folder finishes
that swap (or, with no finished staging folder, puts the old results back).

Every file-system step is done by rank 0 through ``parallel.on_rank0``, so an error
(an output directory that cannot be written) reaches every rank at the same point
instead of leaving the others waiting in a collective call.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import shutil
import socket
import sys
import time
from pathlib import Path

from fenicsfiber.errors import SceneError, Terminated
from fenicsfiber.io.tables import write_json
from fenicsfiber.parallel import on_rank0

_log = logging.getLogger(__name__)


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


def _process_start(pid: int) -> str | None:
    """The start time of process ``pid`` in clock ticks since boot (Linux), None where
    unknown: with the pid it tells a live owner from a new process that got its pid."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _alive(owner: dict) -> bool:
    pid = owner.get("pid")
    if not isinstance(pid, int):
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's live process
    started = owner.get("process_start")
    return started is None or _process_start(pid) in (None, started)


class FolderLock:
    """``with FolderLock(folder, comm):`` the one run that writes ``folder`` (and its
    staging, failed and checkpoint siblings).  Rank 0 creates ``<folder>.lock``
    exclusively; a live owner's lock is refused with OSError(EBUSY) naming it, on every
    rank; a dead owner's (same host) is removed with a warning.  Collective on entry."""

    def __init__(self, folder: Path, comm):
        self.path = Path(folder).with_name(Path(folder).name + ".lock")
        self.comm = comm
        self._mine = None

    def __enter__(self):
        on_rank0(self.comm, self._take)
        return self

    def _take(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = {"host": socket.gethostname(), "pid": os.getpid(), "process_start": _process_start(os.getpid()),
              "started": time.strftime("%Y-%m-%d %H:%M:%S"), "command": " ".join(sys.argv)}
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = self._owner()
                if owner is None:  # being written this instant, or emptied: look again
                    time.sleep(0.2)
                    owner = self._owner() or {}
                if owner.get("host") == me["host"] and not _alive(owner):
                    _log.warning("removing the stale lock %s of a run that is gone (pid %s, started %s)",
                                 self.path, owner.get("pid"), owner.get("started"))
                    self.path.unlink(missing_ok=True)
                    continue
                raise OSError(errno.EBUSY, f"another run is writing this result folder (pid {owner.get('pid')} "
                              f"on {owner.get('host')}, started {owner.get('started')}: {owner.get('command')}); "
                              "wait for it to end, or give another output.directory (if that run is gone, "
                              "delete the lock file)", str(self.path)) from None
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            self._mine = me
            return
        raise OSError(errno.EBUSY, "could not take the lock of this result folder", str(self.path))

    def _owner(self) -> dict | None:
        try:
            owner = json.loads(self.path.read_text())
        except FileNotFoundError:
            return {}
        except (OSError, ValueError):
            return None
        return owner if isinstance(owner, dict) else None

    def __exit__(self, *exc) -> bool:
        # rank 0 alone, no collective: the other ranks may not have got here
        if self.comm.rank == 0 and self._mine is not None:
            if self._owner() == self._mine:
                self.path.unlink(missing_ok=True)
            self._mine = None
        return False


def finish_interrupted_swap(final: Path) -> None:
    """``replace_folder`` killed between its two renames left ``<final>.replaced`` (the
    old results) and no ``<final>``: its staging folder ``<final>.partial`` was complete
    (it is swapped in only then), so the swap is finished; without one the old results
    go back.  Call with the folder's lock held (no run is writing it)."""
    final = Path(final)
    old, staged = final.with_name(final.name + ".replaced"), final.with_name(final.name + ".partial")
    if final.exists() or not old.exists():
        return
    if staged.exists():
        os.replace(staged, final)
        shutil.rmtree(old, ignore_errors=True)
        _log.warning("finished the swap of %s that a killed run left halfway (its new results are in place)", final)
    else:
        os.replace(old, final)
        _log.warning("put %s back from %s, which a killed run left halfway through a swap", final, old.name)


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

    def __init__(self, final: Path, comm, keep_failed: bool = True, lock: bool = True):
        self.final, self.comm, self.keep_failed = Path(final), comm, keep_failed
        self.path = self.final.with_name(self.final.name + ".partial")
        self.failed = self.final.with_name(self.final.name + ".failed")
        # the caller holds the folder's lock where lock is False (a traction run, its checkpoints)
        self.lock = FolderLock(self.final, comm) if lock else None

    def __enter__(self) -> Path:
        if self.lock is not None:
            self.lock.__enter__()

        def stage():
            finish_interrupted_swap(self.final)
            shutil.rmtree(self.path, ignore_errors=True)  # a killed run's leftovers
            self.path.mkdir(parents=True)
            probe = self.path / ".writable"  # mkdir can succeed where files cannot be written
            probe.write_text("")
            probe.unlink()

        try:
            on_rank0(self.comm, stage)
        except BaseException:
            if self.lock is not None:
                self.lock.__exit__()
            raise
        return self.path

    def __exit__(self, kind, error, traceback) -> bool:
        try:
            return self._finish(kind, error)
        finally:
            if self.lock is not None:
                self.lock.__exit__()

    def _finish(self, kind, error) -> bool:
        if kind is None:
            self.comm.barrier()  # every rank's files (XDMF) are closed

            def commit():
                shutil.rmtree(self.failed, ignore_errors=True)
                replace_folder(self.path, self.final)

            on_rank0(self.comm, commit)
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
