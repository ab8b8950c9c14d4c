"""An FMU's extracted copy in the temp folder: made for one instance, removed with it.

fmpy loads an FMU's binary from an unpacked copy. `extract_fmu` unpacks into a fresh
`<temp>/fmu-<instance>-XXXXXXXX/` folder and returns an `ExtractedFmu` that removes it:

- when its instance is freed (`remove()`, which `FmuUnit.close` calls);
- when it is garbage-collected or the process exits normally without freeing it
  (a `weakref.finalize`, which also runs at interpreter exit);
- when its process died without either (kill -9, a crash): the folder holds an
  `.owner.lock` file its process keeps `flock`ed; every later extraction sweeps the
  temp folder and removes each `fmu-*` folder whose lock nobody holds any more. The
  kernel drops a dead process's locks, so a live owner's folder is never touched, in
  this process or any other.

The temp folder is `tempfile.gettempdir()` (`$TMPDIR`, else the system's).
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
import tempfile
import weakref
from pathlib import Path

import fmpy

__all__ = ["ExtractedFmu", "extract_fmu", "sweep_orphans", "PREFIX", "OWNER_LOCK"]

PREFIX = "fmu-"
OWNER_LOCK = ".owner.lock"


def _remove(folder: str, lock_fd: int, owner_pid: int) -> None:
    if os.getpid() != owner_pid:  # a forked child's copy of the object: the folder is its parent's
        return
    shutil.rmtree(folder, ignore_errors=True)
    os.close(lock_fd)  # after the removal, so no sweeper sees an unlocked half-removed folder


def _locked_owner_file(folder: Path) -> int:
    """Create `folder/.owner.lock` already locked: written under a temporary name, flocked, then renamed."""
    staging = folder / f"{OWNER_LOCK}.{os.getpid()}"
    fd = os.open(staging, os.O_CREAT | os.O_WRONLY | os.O_TRUNC | os.O_CLOEXEC, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.write(fd, f"{os.getpid()}\n".encode())
        os.rename(staging, folder / OWNER_LOCK)
    except BaseException:
        os.close(fd)
        raise
    return fd


class ExtractedFmu:
    """The unpacked copy of one FMU archive, owned by this process until `remove()`."""

    def __init__(self, archive: Path | str, instance: str) -> None:
        self.archive = Path(archive)
        safe = re.sub(r"[^A-Za-z0-9._:-]", "_", instance)[:64]
        self.folder = Path(tempfile.mkdtemp(prefix=f"{PREFIX}{safe}-"))
        try:
            lock_fd = _locked_owner_file(self.folder)
        except BaseException:
            shutil.rmtree(self.folder, ignore_errors=True)
            raise
        self._finalizer = weakref.finalize(self, _remove, str(self.folder), lock_fd, os.getpid())
        try:
            fmpy.extract(str(self.archive), unzipdir=str(self.folder))
        except BaseException:
            self.remove()
            raise

    @property
    def removed(self) -> bool:
        return not self._finalizer.alive

    def remove(self) -> None:
        """Delete the folder (idempotent)."""
        self._finalizer()


def sweep_orphans(temp_dir: Path | str | None = None) -> list[Path]:
    """Remove the extracted FMU folders whose process is gone; returns the folders removed."""
    root = Path(temp_dir) if temp_dir is not None else Path(tempfile.gettempdir())
    removed: list[Path] = []
    try:
        entries = list(os.scandir(root))
    except OSError:
        return removed
    for entry in entries:
        if not entry.name.startswith(PREFIX) or not entry.is_dir(follow_symlinks=False):
            continue
        lock = Path(entry.path) / OWNER_LOCK
        try:
            fd = os.open(lock, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:  # no lock file: not ours, or still being made
            continue
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # its owner is alive
                continue
            shutil.rmtree(entry.path, ignore_errors=True)
            removed.append(Path(entry.path))
        finally:
            os.close(fd)
    return removed


def extract_fmu(archive: Path | str, instance: str) -> ExtractedFmu:
    """Unpack `archive` for `instance`, after removing what dead processes left behind."""
    sweep_orphans()
    return ExtractedFmu(archive, instance)
