"""Advisory file locks (fcntl.flock) serialising writers across threads and processes.

flock locks belong to an open file description, so two opens of the same file conflict even inside one
process, and the kernel drops the lock when its holder dies (`kill -9` included): a crashed writer never
leaves a stale lock behind. A lock file can be replaced under us (its map deleted and re-created while
we waited), so after taking the lock we check that the path still names the file we locked.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from collections.abc import Iterator
from pathlib import Path

from index.errors import MapBusy

#: A map folder's cross-process writer lock file (one writer per map; index/map.py).
WRITER_LOCK = "writer.lock"

_POLL_S = 0.005


class LockGone(Exception):
    """The lock file disappeared (its folder was deleted) before or while we waited for it."""


@contextlib.contextmanager
def exclusive_lock(path: Path, *, timeout_s: float, name: str, create: bool = True) -> Iterator[None]:
    """Hold an exclusive flock on `path` for the `with` body.

    Raises `MapBusy` after `timeout_s` and `LockGone` when `path` (or its folder) no longer exists,
    which callers turn into `MapNotFound`.
    """
    flags = os.O_RDWR | (os.O_CREAT if create else 0)
    try:
        fd = os.open(path, flags, 0o644)
    except FileNotFoundError as exc:
        raise LockGone(str(path)) from exc
    try:
        deadline = time.monotonic() + timeout_s
        delay = _POLL_S
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise MapBusy(name, timeout_s) from None
                time.sleep(delay)
                delay = min(delay * 2, 0.1)
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if not same:
            raise LockGone(str(path))
        yield
    finally:
        os.close(fd)  # releases the lock
