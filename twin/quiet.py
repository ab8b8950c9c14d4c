"""Silence what C libraries print on the process's own stdout and stderr.

PyBullet prints its build time on import (`pybullet build time: ...`, on stderr) and an
`argv[0]=` line on stdout for every client it connects. Those lines are C `printf`s: they
bypass `sys.stdout`, so redirecting Python's streams does not catch them. `c_output_silenced`
points file descriptors 1 and 2 at the null device while its block runs, flushes C's own
buffers before giving them back, and restores them afterwards. Python's streams are
flushed first, so nothing written before the block is lost.

The redirection is process-wide: another thread writing to fd 1 or 2 during the block
loses that output. Blocks are short (an import, a connect) and hold a lock, so nested or
concurrent blocks restore the descriptors in the right order.
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["c_output_silenced"]

_LOCK = threading.RLock()
_LIBC: ctypes.CDLL | None
try:
    _LIBC = ctypes.CDLL(None)
except OSError:  # no C library to flush (not expected on Linux or macOS)
    _LIBC = None


def _flush_all() -> None:
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed or broken stream has nothing to flush
                pass
    if _LIBC is not None:
        _LIBC.fflush(None)  # C's stdio buffers: a pipe's stdout holds `argv[0]=` until flushed


@contextmanager
def c_output_silenced(fds: tuple[int, ...] = (1, 2)) -> Iterator[None]:
    """Run the block with `fds` (default stdout and stderr) on the null device, then restore them."""
    with _LOCK:
        _flush_all()
        saved: list[tuple[int, int]] = []
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            for fd in fds:
                try:
                    saved.append((fd, os.dup(fd)))
                except OSError:  # the descriptor is not open: nothing to silence
                    continue
                os.dup2(null, fd)
            yield
        finally:
            _flush_all()
            for fd, copy in reversed(saved):
                os.dup2(copy, fd)
                os.close(copy)
            os.close(null)
