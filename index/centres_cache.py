"""A derived, fixed-row-size file of every frame's SCC centres: the hot path of `fetch_centres`.

Lance's `take` of 20 rows costs ~3-4 ms here however few columns it reads (its async runtime, under a
loaded 2-core machine), which alone breaks the 2 ms search + fetch budget. So the centres are also kept
in `index/centres.slab`, one row per FAISS key at offset `key * row_bytes`:

    row = centres [C x Dc] float16 little-endian | centre_xyz [C x 3] float32 little-endian

and a fetch is one `pread` per frame. The file is a cache, never the truth: every row read from it is
checked against the `centres_digest` the Lance record holds for that key (which includes the key, so a
row at the wrong offset, a hole of zeros, a torn or stale write all fail); a row that fails is read from
Lance instead (its digest checked there too) and written back. Keys are never reused within a map, so
the bytes of a key never change, and concurrent writers of one slot (threads, processes) write the
same bytes. Nothing is fsynced: after a power cut a lost row is simply refetched.

Space: the file is sparse in the key space; rows of deleted or replaced frames stay until the map is
deleted (`rebuild` rewrites it with the live rows only).
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from index.config import MapConfig
from index.digests import centres_digest
from index.durability import tmp_name

log = logging.getLogger(__name__)

SLAB_NAME = "centres.slab"


class CentresSlab:
    """The centres file of one opened map (see the module docstring). Thread-safe."""

    def __init__(self, path: Path, config: MapConfig, writable: bool) -> None:
        """Open (creating it when `writable`) the slab at `path`; a missing read-only slab reads as empty."""
        self.path = path
        self._c = config.num_centres
        self._dc = config.centre_dim
        self._features_bytes = self._c * self._dc * 2
        self.row_bytes = self._features_bytes + self._c * 3 * 4
        self._writable = writable
        self._lock = threading.Lock()
        self._fd: int | None = None
        self._open()

    def _open(self) -> None:
        flags = os.O_RDWR | os.O_CREAT if self._writable else os.O_RDONLY
        try:
            self._fd = os.open(self.path, flags, 0o644)
        except OSError as exc:
            log.info("centres slab %s unavailable (%s); reading centres from the records", self.path, exc)
            self._fd = None

    def read(self, keys: np.ndarray, digests: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows of `keys` [N] int64 whose bytes match `digests` [N x 16] uint8.

        Returns features [N x C x Dc] float16, xyz [N x C x 3] float32 and ok [N] bool: the rows that
        failed (missing, hole, torn, corrupt) have ok False and unspecified content.
        """
        n = int(keys.size)
        features = np.empty((n, self._c, self._dc), dtype="<f2")
        xyz = np.empty((n, self._c, 3), dtype="<f4")
        ok = np.zeros(n, dtype=bool)
        fd = self._fd
        if fd is None:
            return features, xyz, ok
        for i in range(n):
            try:
                raw = os.pread(fd, self.row_bytes, int(keys[i]) * self.row_bytes)
            except OSError:  # closed under us, or an I/O error: the records answer instead
                return features, xyz, np.zeros(n, dtype=bool)
            if len(raw) != self.row_bytes:
                continue
            f = np.frombuffer(raw, dtype="<f2", count=self._c * self._dc).reshape(self._c, self._dc)
            x = np.frombuffer(raw, dtype="<f4", offset=self._features_bytes).reshape(self._c, 3)
            if centres_digest(int(keys[i]), f, x) == digests[i].tobytes():
                features[i] = f
                xyz[i] = x
                ok[i] = True
        return features, xyz, ok

    def write(self, keys: np.ndarray, features: np.ndarray, xyz: np.ndarray) -> None:
        """Store rows: features [N x C x Dc] float16 and xyz [N x C x 3] float32 of `keys` [N].

        Failures are logged, not raised: the slab only accelerates reads.
        """
        if not self._writable:
            return
        # Under the lock: a descriptor closed by `close` meanwhile could already name another file.
        with self._lock:
            if self._fd is None:
                return
            try:
                _write_rows(self._fd, self.row_bytes, keys, features, xyz)
            except OSError as exc:
                log.warning("could not write the centres slab %s: %s", self.path, exc)

    def rebuild(self, rows: Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
        """Replace the slab by one holding exactly `rows` (batches of keys, features, xyz as in
        `write`): drops the rows of deleted and replaced frames. The swap is one rename."""
        if not self._writable:
            return
        tmp = tmp_name(self.path)
        try:
            fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            try:
                for keys, features, xyz in rows:
                    _write_rows(fd, self.row_bytes, keys, features, xyz)
            finally:
                os.close(fd)
            with self._lock:
                os.replace(tmp, self.path)
                old, self._fd = self._fd, None
                self._open()
            if old is not None:
                os.close(old)
        except OSError as exc:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            log.warning("could not rebuild the centres slab %s: %s", self.path, exc)

    def stored_rows(self) -> int:
        """Rows the file holds space for (it is sparse: its allocated bytes, not its length)."""
        try:
            st = os.stat(self.path)
        except OSError:
            return 0
        return min(st.st_size, st.st_blocks * 512) // self.row_bytes

    def reopen_if_replaced(self) -> None:
        """Follow a `rebuild` by another process (it renamed a new file over ours)."""
        with self._lock:
            fd = self._fd
            try:
                same = fd is not None and os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except OSError:
                same = False
            if same:
                return
            self._fd = None
            self._open()
        if fd is not None:
            os.close(fd)

    def close(self) -> None:
        """Release the file (later reads miss and fall back to the records)."""
        with self._lock:
            fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


def _write_rows(fd: int, row_bytes: int, keys: np.ndarray, features: np.ndarray, xyz: np.ndarray) -> None:
    f = np.ascontiguousarray(features, dtype="<f2").reshape(len(keys), -1).view(np.uint8)
    x = np.ascontiguousarray(xyz, dtype="<f4").reshape(len(keys), -1).view(np.uint8)
    for k, fr, xr in zip(keys, f, x, strict=True):
        os.pwritev(fd, [memoryview(fr), memoryview(xr)], int(k) * row_bytes)
