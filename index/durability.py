"""Crash-safe file writes: temporary file, fsync, rename, fsync of the folder.

A rename within one folder is atomic on POSIX file systems, so a reader sees the old file or the new
one, never a mix; the fsyncs order the writes so that after a power cut the new name never points at
data that did not reach the disk. (A `kill -9` alone would not need them: the page cache survives.)
"""

from __future__ import annotations

import contextlib
import os
import secrets
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import BinaryIO, TypeVar

T = TypeVar("T")
R = TypeVar("R")

TMP_MARK = ".tmp-"
_IO_THREADS = 8
_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


def parallel_io(fn: Callable[[T], R], items: Iterable[T]) -> list[R]:
    """`[fn(x) for x in items]` on a shared I/O thread pool.

    Concurrent fsyncs are far cheaper than sequential ones (ext4 folds them into one journal commit:
    6 files take ~2 ms together against ~8 ms each here), and hashing releases the GIL.
    """
    global _pool
    items = list(items)
    if len(items) <= 1:
        return [fn(x) for x in items]
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=_IO_THREADS, thread_name_prefix="index-io")
    return list(_pool.map(fn, items))


def fsync_dir(path: Path) -> None:
    """Make the folder's entries (created, renamed, deleted names) durable."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_file(path: Path) -> None:
    """Make a file's contents durable (a read-only descriptor is enough for fsync on Linux)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def tmp_name(path: Path) -> Path:
    """A unique temporary name next to `path` (same folder, hence same file system for the rename)."""
    return path.with_name(f"{path.name}{TMP_MARK}{os.getpid()}-{secrets.token_hex(4)}")


@contextlib.contextmanager
def atomic_file(path: Path) -> Iterator[BinaryIO]:
    """Write `path` atomically: yields a file to write; on success it replaces `path` durably.

    On an exception the temporary file is removed and `path` is untouched.
    """
    tmp = tmp_name(path)
    try:
        with open(tmp, "xb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def atomic_write(path: Path, data: bytes) -> None:
    """Replace `path` by `data` atomically and durably."""
    with atomic_file(path) as f:
        f.write(data)


def remove_stale_tmp(folder: Path, stem: str, min_age_s: float = 0.0) -> int:
    """Delete leftovers of interrupted `atomic_file` writes of `folder/stem*` older than `min_age_s`."""
    removed = 0
    now = time.time()
    with contextlib.suppress(FileNotFoundError):
        for entry in os.scandir(folder):
            if entry.name.startswith(stem) and TMP_MARK in entry.name:
                with contextlib.suppress(FileNotFoundError):
                    if now - entry.stat().st_mtime >= min_age_s:
                        os.unlink(entry.path)
                        removed += 1
    return removed
