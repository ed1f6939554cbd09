"""Per-row digests: what lets every read check exactly the bytes it read.

File checksums (`index.checksums`) prove a whole file is as written, but hashing a data file costs its
full size while a query reads 20 rows of it. So each row also carries four 128-bit digests (SHA-256
truncated to 16 bytes; SHA-256 because CPUs with the SHA extensions hash it ~2.5x faster than BLAKE2b,
which matters on the query path: 20 rows of centres are ~1 MB), one per group of columns read together
(a fifth, "keypoints", only in maps created with keypoints: `MapConfig.keypoint_bytes` > 0):

  ident       key, frame_id                       read at every open (the id mapping)
  descriptor  key, descriptor                      read when the FAISS index is built or caught up
  centres     key, centres, centre_xyz             read by `fetch_centres` (the query hot path)
  record      key, frame_id, pose, intrinsics, timestamp, fingerprint, points   read by `get_frame`
  keypoints   key, kp_xyz, kp_desc                 read by `fetch_keypoints` (pose verification)

Each digest starts with its group's domain tag and includes the row's key, so a digest copied from
another row or group never verifies. Variable-length fields are length-prefixed so concatenations are
unambiguous. Arrays are hashed in little-endian byte order, the same on every machine.
"""

from __future__ import annotations

import hashlib
import struct

import numpy as np

DIGEST_SIZE = 16

# Fixed-length (16-byte) domain tags, so no group's input is a prefix of another's.
_DOMAIN = {
    "ident": b"placerec-ident\x00\x00",
    "descriptor": b"placerec-desc\x00\x00\x00",
    "centres": b"placerec-centres",
    "record": b"placerec-record\x00",
    "keypoints": b"placerec-keypts\x00",
}
assert all(len(tag) == DIGEST_SIZE for tag in _DOMAIN.values())


class _Truncated:
    """A SHA-256 whose digest is its first `DIGEST_SIZE` bytes."""

    def __init__(self, group: str, key: int) -> None:
        self._h = hashlib.sha256(_DOMAIN[group])
        self._h.update(struct.pack("<q", int(key)))

    def update(self, data: bytes | memoryview) -> None:
        self._h.update(data)

    def digest(self) -> bytes:
        return self._h.digest()[:DIGEST_SIZE]


def _hasher(group: str, key: int) -> _Truncated:
    return _Truncated(group, key)


def _text(h: _Truncated, text: str) -> None:
    data = text.encode("utf-8")
    h.update(struct.pack("<I", len(data)))
    h.update(data)


def _le(arr: np.ndarray, dtype: str) -> memoryview:
    # A flat uint8 view: memoryview.cast refuses empty multi-dimensional arrays (frames with 0 points).
    return memoryview(np.ascontiguousarray(arr, dtype=dtype).reshape(-1).view(np.uint8))


def ident_digest(key: int, frame_id: str) -> bytes:
    """Digest of the id mapping of one row."""
    h = _hasher("ident", key)
    _text(h, frame_id)
    return h.digest()


def descriptor_digest(key: int, descriptor: np.ndarray) -> bytes:
    """Digest of one row's global descriptor [D] float32."""
    h = _hasher("descriptor", key)
    h.update(_le(descriptor, "<f4"))
    return h.digest()


def centres_digest(key: int, centres: np.ndarray, centre_xyz: np.ndarray) -> bytes:
    """Digest of one row's centres [C x Dc] float16 and centre coordinates [C x 3] float32."""
    h = _hasher("centres", key)
    h.update(_le(centres, "<f2"))
    h.update(_le(centre_xyz, "<f4"))
    return h.digest()


def record_digest(
    key: int,
    frame_id: str,
    timestamp: float | None,
    model_fingerprint: str,
    pose: np.ndarray,
    intrinsics: tuple[float, float, float, float, int, int],
    points: np.ndarray,
) -> bytes:
    """Digest of one row's remaining fields (pose [4 x 4] float64, points [P x 9] float16, ...)."""
    h = _hasher("record", key)
    _text(h, frame_id)
    h.update(b"\x00" if timestamp is None else b"\x01" + struct.pack("<d", timestamp))
    _text(h, model_fingerprint)
    h.update(_le(pose, "<f8"))
    fx, fy, cx, cy, width, height = intrinsics
    h.update(struct.pack("<ddddii", fx, fy, cx, cy, width, height))
    h.update(struct.pack("<I", points.shape[0]))
    h.update(_le(points, "<f2"))
    return h.digest()


def keypoints_digest(key: int, xyz: np.ndarray, descriptors: np.ndarray) -> bytes:
    """Digest of one row's keypoints: xyz [K x 3] float32 and descriptors [K x B] uint8."""
    h = _hasher("keypoints", key)
    h.update(struct.pack("<II", xyz.shape[0], descriptors.shape[1] if descriptors.ndim == 2 else 0))
    h.update(_le(xyz, "<f4"))
    h.update(_le(descriptors, "u1"))
    return h.digest()
