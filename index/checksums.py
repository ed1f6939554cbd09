"""Whole-file checksums (SHA-256) of the files a map version consists of.

Lance never rewrites a file once written (new versions add files), so one checksum per file, taken
when the version is committed, stays valid for the map's life; verifying a version means hashing the
files it references and comparing. hashlib releases the GIL on large buffers, so files are hashed in
parallel threads where there are cores for it. SHA-256 rather than BLAKE2b: CPUs with the SHA
extensions (the development VM has them) hash it ~2.5x faster (~1.4 GiB/s against ~0.55 GiB/s).
"""

from __future__ import annotations

import hashlib
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ALGORITHM = "sha256"
_CHUNK = 1 << 20


@dataclass(frozen=True)
class FileSum:
    """Size and SHA-256 (hex) of one file."""

    size: int
    digest: str

    def to_list(self) -> list[object]:
        """Compact JSON form `[size, digest]`."""
        return [self.size, self.digest]

    @classmethod
    def from_list(cls, value: list[object]) -> FileSum:
        """Inverse of `to_list`."""
        size, digest = value
        if not isinstance(size, int) or not isinstance(digest, str):
            raise ValueError(f"bad file checksum entry {value!r}")
        return cls(size, digest)


def hash_bytes(data: bytes | memoryview) -> str:
    """SHA-256 hex of a buffer."""
    return hashlib.sha256(data).hexdigest()


def hash_file(path: Path, *, fsync: bool = False) -> FileSum:
    """Checksum of a file; with `fsync`, also make its contents durable (same descriptor, one pass)."""
    h = hashlib.sha256()
    size = 0
    fd = os.open(path, os.O_RDONLY)
    try:
        with os.fdopen(os.dup(fd), "rb", buffering=0) as f:
            while chunk := f.read(_CHUNK):
                h.update(chunk)
                size += len(chunk)
        if fsync:
            os.fsync(fd)
    finally:
        os.close(fd)
    return FileSum(size, h.hexdigest())


def verify_files(base: Path, expected: dict[str, FileSum], threads: int = 2) -> list[tuple[str, str]]:
    """Hash `base / relpath` for every entry; return `(relpath, problem)` for each that fails.

    A file is checked for size first (a cheap stat catches truncation without reading it).
    """

    def check(item: tuple[str, FileSum]) -> tuple[str, str] | None:
        rel, want = item
        path = base / rel
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            return rel, "file is missing"
        if size != want.size:
            return rel, f"size {size} bytes, recorded {want.size}"
        got = hash_file(path)
        if got.digest != want.digest:
            return rel, f"{ALGORITHM} mismatch (file changed after it was committed)"
        return None

    items = sorted(expected.items())
    if threads <= 1 or len(items) <= 1:
        results = [check(i) for i in items]
    else:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            results = list(pool.map(check, items))
    return [r for r in results if r is not None]
