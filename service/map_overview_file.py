"""The viewer's per-frame state of one map on disk, so that a server opening the map again (a restart,
another replica) loads every frame's pose, timestamp and their JSON instead of writing them again.

Writing 160 000 numbers as JSON is most of a cold 10k-frame trajectory (~60 ms of CPU); loading them
is a read, a checksum and slicing. The file is derived data, valid for ever under the map identity it
names (`index.pose_rows`: a key names one record for ever), whatever version wrote it: a reader keeps
the rows its version holds and reads the others as after a commit. It lives in the map's folder
(deleted with the map) and is written atomically; a file that fails its checksum, names another
identity or does not parse is ignored (the rows are computed as if it were absent).

Layout: magic, a little-endian uint32 header length, a JSON header (map identity, row count, and per
column its dtype, shape and byte length), the columns' bytes in header order, and the SHA-256 of all
that. A column of JSON texts is stored joined by newlines (which JSON text outside a string never
holds and inside one escapes), so loading it is one split.
"""

from __future__ import annotations

import hashlib
import json
import logging
import struct
from pathlib import Path

import numpy as np

from index.durability import atomic_file, remove_stale_tmp

log = logging.getLogger(__name__)

_MAGIC = b"PLACEREC-VIEWER-FRAMES-1\n"
_DIGEST = 32
# Columns of numbers (and the fixed-width ids), stored as their raw bytes.
_ARRAYS = ("keys", "ids", "poses", "times", "missing", "stamp_values")
# Columns of JSON texts (object arrays of bytes), stored joined by newlines.
_TEXTS = ("id_json", "pose_json", "stamp_json")


def save(path: Path, identity: str, rows: dict[str, np.ndarray]) -> None:
    """Write `rows` (the viewer's columns, see `_MapFrames`; `stamps` as objects) to `path`."""
    stamps = rows["stamps"].tolist()
    arrays = {name: np.ascontiguousarray(rows[name]) for name in _ARRAYS if name != "stamp_values"}
    arrays["stamp_values"] = np.array([np.nan if t is None else t for t in stamps], dtype=np.float64)
    for name in _TEXTS:
        arrays[name] = np.frombuffer(b"\n".join(rows[name].tolist()), dtype=np.uint8)
    columns = [(name, a.dtype.str, list(a.shape), a.nbytes) for name, a in arrays.items()]
    head = json.dumps({"map_identity": identity, "rows": len(stamps), "columns": columns}).encode()
    body = b"".join([_MAGIC, struct.pack("<I", len(head)), head, *(a.tobytes() for a in arrays.values())])
    path.parent.mkdir(exist_ok=True)
    remove_stale_tmp(path.parent, path.name, min_age_s=60.0)  # of writers that exited mid-write
    with atomic_file(path) as f:
        f.write(body)
        f.write(hashlib.sha256(body).digest())


def load(path: Path, identity: str) -> dict[str, np.ndarray] | None:
    """The columns saved at `path` for `identity`, or None (no file, or one not to be trusted)."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        log.info("viewer frames file %s unreadable: %s", path, exc)
        return None
    try:
        return _parse(raw, identity)
    except (ValueError, KeyError, TypeError, struct.error) as exc:
        log.warning("viewer frames file %s ignored: %s", path, exc)
        return None


def _parse(raw: bytes, identity: str) -> dict[str, np.ndarray]:
    if not raw.startswith(_MAGIC) or len(raw) < len(_MAGIC) + 4 + _DIGEST:
        raise ValueError("not a viewer frames file")
    body = memoryview(raw)[:-_DIGEST]
    if hashlib.sha256(body).digest() != raw[-_DIGEST:]:
        raise ValueError("checksum mismatch")
    (head_len,) = struct.unpack_from("<I", raw, len(_MAGIC))
    at = len(_MAGIC) + 4
    head = json.loads(bytes(body[at : at + head_len]))
    if head["map_identity"] != identity:
        raise ValueError("written for another map identity")
    at += head_len
    arrays: dict[str, np.ndarray] = {}
    for name, dtype, shape, nbytes in head["columns"]:
        arrays[name] = np.frombuffer(body[at : at + nbytes], dtype=np.dtype(dtype)).reshape(shape)
        at += nbytes
    if at != len(body):
        raise ValueError("columns do not fill the file")
    n = head["rows"]
    keys = arrays["keys"]
    if keys.dtype != np.int64 or len(keys) != n or (n > 1 and not (np.diff(keys) > 0).all()):
        raise ValueError("keys not int64 and strictly increasing")
    out = {name: arrays[name] for name in _ARRAYS if name != "stamp_values"}
    if out["poses"].shape != (n, 16) or any(len(out[c]) != n for c in ("ids", "times", "missing")):
        raise ValueError("columns of unequal length")
    stamps = np.empty(n, dtype=object)
    stamps[:] = [
        None if m else t
        for t, m in zip(arrays["stamp_values"].tolist(), out["missing"].tolist(), strict=True)
    ]
    out["stamps"] = stamps
    for name in _TEXTS:
        texts = arrays[name].tobytes().split(b"\n") if n else []
        if len(texts) != n:
            raise ValueError(f"{name}: {len(texts)} texts for {n} rows")
        out[name] = np.empty(n, dtype=object)
        out[name][:] = texts
    return out
