"""The persisted FAISS index: a checksummed cache next to the records, keyed by map version.

File `index/v<version>-<kind>.faiss`:
    magic "PLRCFAISS\\x01" | u32 header length | header JSON | FAISS bytes | SHA-256 of all before
The header names the map (its uuid, so a cache never crosses to a re-created map of the same name),
the version and the checksum of that version's Lance manifest (so "keyed by version" means by content,
not just by number), the kind and the dimension.

A cache is only ever an accelerator: one that is missing, stale, foreign or corrupt is reported and
the index is caught up or rebuilt from the records. Since keys are never reused within a map, any
cache of the map can be caught up to any version by adding the keys it lacks and dropping the ones the
version lacks (see `VectorIndex.synced`), so a writer need not rewrite it on every commit.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path

from index.checksums import hash_bytes
from index.durability import atomic_file, remove_stale_tmp
from index.faiss_index import VectorIndex

CACHE_DIR = "index"
_MAGIC = b"PLRCFAISS\x01"
_DIGEST_LEN = 32
_NAME = re.compile(r"^v(\d{12})-(flat|hnsw)\.faiss$")


class CacheInvalid(Exception):
    """A cache file that cannot be used (the message says why)."""


@dataclass(frozen=True)
class CacheHeader:
    """What a cache file says about itself."""

    map_uuid: str
    version: int
    lance_manifest_digest: str
    kind: str
    dim: int
    ntotal: int


def cache_path(cache_dir: Path, version: int, kind: str) -> Path:
    """Where the cache of `version` of `kind` lives."""
    return cache_dir / f"v{version:012d}-{kind}.faiss"


def write_cache(cache_dir: Path, header: CacheHeader, index: VectorIndex) -> Path:
    """Write the cache atomically (temp file, fsync, rename, fsync folder); returns its path."""
    cache_dir.mkdir(exist_ok=True)
    head = json.dumps(header.__dict__, sort_keys=True).encode()
    body = _MAGIC + struct.pack("<I", len(head)) + head + index.to_bytes()
    path = cache_path(cache_dir, header.version, header.kind)
    with atomic_file(path) as f:
        f.write(body)
        f.write(bytes.fromhex(hash_bytes(body)))
    return path


def read_cache(path: Path, map_uuid: str, dim: int) -> tuple[VectorIndex, CacheHeader]:
    """Load and verify a cache; raises `CacheInvalid` (checksum, truncation, other map, bad content)."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CacheInvalid(f"unreadable: {exc}") from exc
    if len(raw) < len(_MAGIC) + 4 + _DIGEST_LEN or not raw.startswith(_MAGIC):
        raise CacheInvalid("not a cache file (bad magic or truncated)")
    body, digest = raw[:-_DIGEST_LEN], raw[-_DIGEST_LEN:]
    if hash_bytes(body) != digest.hex():
        raise CacheInvalid("checksum mismatch")
    (head_len,) = struct.unpack_from("<I", body, len(_MAGIC))
    start = len(_MAGIC) + 4
    try:
        header = CacheHeader(**json.loads(body[start : start + head_len]))
    except (ValueError, TypeError) as exc:
        raise CacheInvalid(f"bad header: {exc}") from exc
    if header.map_uuid != map_uuid:
        raise CacheInvalid("belongs to another map (uuid differs)")
    if header.dim != dim:
        raise CacheInvalid(f"dimension {header.dim}, the map has {dim}")
    try:
        index = VectorIndex.from_bytes(body[start + head_len :])
    except (RuntimeError, ValueError) as exc:
        raise CacheInvalid(f"FAISS could not load it: {exc}") from exc
    if index.kind != header.kind or index.ntotal != header.ntotal:
        raise CacheInvalid("content disagrees with its header")
    return index, header


def list_caches(cache_dir: Path) -> list[tuple[int, str, Path]]:
    """`(version, kind, path)` of every cache file, newest version first."""
    out = []
    with contextlib.suppress(FileNotFoundError):
        for entry in os.scandir(cache_dir):
            m = _NAME.match(entry.name)
            if m:
                out.append((int(m.group(1)), m.group(2), Path(entry.path)))
    return sorted(out, key=lambda t: t[0], reverse=True)


def prune_caches(cache_dir: Path, written_version: int) -> None:
    """Remove caches older than `written_version` (newer ones may be another process's, keep them) and
    temp files of interrupted writes older than a minute."""
    for version, _, path in list_caches(cache_dir):
        if version < written_version:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
    remove_stale_tmp(cache_dir, "v", min_age_s=60.0)
