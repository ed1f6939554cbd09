"""Frame records: what the store keeps per database frame, and their validation.

Conventions: poses are 4x4 camera->map transforms in metres, OpenCV camera axes (x right, y down,
z forward); the global descriptor is L2-normalised so inner products are cosine scores.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from index.config import MapConfig
from index.errors import InvalidRecord, ModelMismatch
from index.names import validate_frame_id

# Tolerances for "rigid": rotation orthonormal to 1e-4 and proper (det +1); the bottom row exact-ish.
# Poses arrive as 16 JSON numbers, often from float32 trackers, so 1e-4 leaves room for that rounding.
_ROTATION_TOL = 1e-4
_BOTTOM_ROW_TOL = 1e-6
# Descriptors are normalised by the network in float32; a 1e-3 band accepts that rounding only.
_NORM_TOL = 1e-3
POINT_CHANNELS = 9  # xyz, normal, rgb


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the frame's camera, in pixels, and the image size."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


@dataclass(frozen=True, eq=False)
class Keypoints:
    """Keypoints of one frame, lifted to 3D with its depth (for verifying a pose by matching them).

      xyz          [K x 3] float32  positions in the camera frame, metres, OpenCV axes
      descriptors  [K x B] uint8    binary descriptors, B = MapConfig.keypoint_bytes (ORB: 32)
    Row i of both is keypoint i. K may be 0 (e.g. a frame sent without colour).
    """

    xyz: np.ndarray
    descriptors: np.ndarray

    @property
    def count(self) -> int:
        """K, the number of keypoints."""
        return int(np.shape(self.xyz)[0]) if np.ndim(self.xyz) else 0

    @classmethod
    def empty(cls, descriptor_bytes: int) -> Keypoints:
        """No keypoints (K = 0), read-only arrays of the right shapes."""
        xyz = np.zeros((0, 3), dtype=np.float32)
        desc = np.zeros((0, descriptor_bytes), dtype=np.uint8)
        xyz.setflags(write=False)
        desc.setflags(write=False)
        return cls(xyz, desc)


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """One database frame as stored.

    Arrays (copied to the dtypes below by `normalize_record`):
      pose        [4 x 4]  float64  camera->map, metres, OpenCV axes
      descriptor  [D]      float32  global descriptor, L2-normalised (D = MapConfig.descriptor_dim)
      centres     [C x Dc] float16  SCC centre features (C = num_centres, Dc = centre_dim)
      centre_xyz  [C x 3]  float32  centre coordinates in the camera frame
      points      [P x 9]  float16  xyz, normal, rgb in [0, 1]; P <= MapConfig.max_points
    `timestamp` is the capture time in seconds (any epoch), or None.
    `keypoints` (see `Keypoints`): a map created with keypoints (`MapConfig.keypoint_bytes` > 0) stores
    them for every frame (None is stored as K = 0); a map without keypoints refuses non-empty ones,
    and its records read back with None.
    """

    frame_id: str
    pose: np.ndarray
    intrinsics: Intrinsics
    model_fingerprint: str
    descriptor: np.ndarray
    centres: np.ndarray
    centre_xyz: np.ndarray
    points: np.ndarray
    timestamp: float | None = None
    keypoints: Keypoints | None = None


def _array(record_id: str, name: str, value: object, dtype: type, shape: tuple[int, ...]) -> np.ndarray:
    """`value` as a C-contiguous read-only array of `dtype` and exactly `shape` (-1 = any length)."""
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise InvalidRecord(record_id, name, f"not an array: {exc}") from exc
    if arr.dtype.kind not in "fiu":
        raise InvalidRecord(record_id, name, f"must be numeric, got dtype {arr.dtype}")
    if arr.ndim != len(shape) or any(s not in (-1, a) for s, a in zip(shape, arr.shape, strict=True)):
        want = " x ".join("N" if s == -1 else str(s) for s in shape)
        raise InvalidRecord(record_id, name, f"shape {list(arr.shape)}, expected [{want}]")
    # Checked in the input's own dtype: no float64 copy of a few thousand points per frame.
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise InvalidRecord(record_id, name, "contains NaN or infinity")
    with np.errstate(over="ignore"):
        out = np.ascontiguousarray(arr, dtype=dtype)
    # A narrowing cast (to float16 above all) turns finite values beyond its range into infinities.
    if out.dtype.itemsize < arr.dtype.itemsize and not np.isfinite(out).all():
        raise InvalidRecord(
            record_id, name, f"values overflow {np.dtype(dtype).name} (|x| > {np.finfo(dtype).max:g})"
        )
    out.setflags(write=False)
    return out


def _check_pose(record_id: str, pose: np.ndarray) -> None:
    rotation = pose[:3, :3]
    error = np.abs(rotation.T @ rotation - np.eye(3)).max()
    if error > _ROTATION_TOL:
        raise InvalidRecord(record_id, "pose", f"rotation is not orthonormal (max |R^T R - I| = {error:.2e})")
    det = float(np.linalg.det(rotation))
    if det < 0:
        raise InvalidRecord(record_id, "pose", f"rotation is a reflection (det = {det:.4f})")
    if np.abs(pose[3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > _BOTTOM_ROW_TOL:
        raise InvalidRecord(record_id, "pose", f"bottom row must be [0, 0, 0, 1], got {pose[3].tolist()}")


def _check_intrinsics(record_id: str, k: object) -> Intrinsics:
    if not isinstance(k, Intrinsics):
        raise InvalidRecord(record_id, "intrinsics", f"must be an Intrinsics, got {type(k).__name__}")
    for name in ("fx", "fy", "cx", "cy"):
        value = getattr(k, name)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise InvalidRecord(record_id, f"intrinsics.{name}", "must be a number")
        if not math.isfinite(float(value)):
            raise InvalidRecord(record_id, f"intrinsics.{name}", "must be finite")
    if k.fx <= 0 or k.fy <= 0:
        raise InvalidRecord(record_id, "intrinsics.fx/fy", "focal lengths must be > 0")
    for name in ("width", "height"):
        value = getattr(k, name)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 < value < 2**31:
            raise InvalidRecord(record_id, f"intrinsics.{name}", "must be a positive int")
    return Intrinsics(float(k.fx), float(k.fy), float(k.cx), float(k.cy), int(k.width), int(k.height))


def _keypoint_count(record_id: str, keypoints: Keypoints) -> int:
    """K as both arrays say it (for a map without keypoints, which only needs to know K > 0)."""
    counts = set()
    for name in ("xyz", "descriptors"):
        try:
            shape = np.shape(getattr(keypoints, name))
        except Exception as exc:  # ragged lists and the like
            raise InvalidRecord(record_id, f"keypoints.{name}", f"not an array: {exc}") from exc
        counts.add(int(shape[0]) if shape else 1)
    return max(counts)


def _check_keypoints(record_id: str, keypoints: object, config: MapConfig, map_name: str) -> Keypoints | None:
    """The record's keypoints in canonical dtypes (empty for None), or None for a map without them."""
    if keypoints is not None and not isinstance(keypoints, Keypoints):
        raise InvalidRecord(
            record_id, "keypoints", f"must be a Keypoints or None, got {type(keypoints).__name__}"
        )
    if not config.has_keypoints:
        if keypoints is not None and _keypoint_count(record_id, keypoints) > 0:
            raise InvalidRecord(
                record_id,
                "keypoints",
                f"map {map_name!r} was created without keypoints (keypoint_bytes = 0); "
                "send the frame without keypoints or ingest it into a map created with keypoints",
            )
        return None
    if keypoints is None:
        return Keypoints.empty(config.keypoint_bytes)
    xyz = _array(record_id, "keypoints.xyz", keypoints.xyz, np.float32, (-1, 3))
    try:
        raw = np.asarray(keypoints.descriptors)
    except Exception as exc:
        raise InvalidRecord(record_id, "keypoints.descriptors", f"not an array: {exc}") from exc
    # Binary descriptors: a cast from another dtype would silently wrap or truncate bits.
    if raw.dtype != np.uint8:
        raise InvalidRecord(record_id, "keypoints.descriptors", f"must be uint8, got dtype {raw.dtype}")
    descriptors = _array(record_id, "keypoints.descriptors", raw, np.uint8, (-1, config.keypoint_bytes))
    if descriptors.shape[0] != xyz.shape[0]:
        raise InvalidRecord(
            record_id,
            "keypoints.descriptors",
            f"{descriptors.shape[0]} descriptors for {xyz.shape[0]} keypoint positions",
        )
    if xyz.shape[0] > config.max_keypoints:
        raise InvalidRecord(
            record_id, "keypoints.xyz", f"{xyz.shape[0]} keypoints, the map allows {config.max_keypoints}"
        )
    return Keypoints(xyz, descriptors)


def normalize_record(record: object, config: MapConfig, map_name: str) -> FrameRecord:
    """Validate `record` against the map's config and return it with canonical dtypes.

    Raises `InvalidRecord` (naming the field) for a bad id, shape, dtype, NaN/inf, non-rigid pose,
    un-normalised descriptor, too many points, bad or too many keypoints, or keypoints sent to a map
    created without them; and `ModelMismatch` for another model's fingerprint. For a map with keypoints,
    `keypoints=None` becomes an empty `Keypoints`; for one without, the result's `keypoints` is None.
    """
    if not isinstance(record, FrameRecord):
        raise InvalidRecord(getattr(record, "frame_id", None), "record", "must be a FrameRecord")
    fid = validate_frame_id(record.frame_id)
    if not isinstance(record.model_fingerprint, str) or not record.model_fingerprint:
        raise InvalidRecord(fid, "model_fingerprint", "must be a non-empty string")
    if record.model_fingerprint != config.model_fingerprint:
        raise ModelMismatch(map_name, fid, config.model_fingerprint, record.model_fingerprint)
    pose = _array(fid, "pose", record.pose, np.float64, (4, 4))
    _check_pose(fid, pose)
    intrinsics = _check_intrinsics(fid, record.intrinsics)
    descriptor = _array(fid, "descriptor", record.descriptor, np.float32, (config.descriptor_dim,))
    norm = float(np.linalg.norm(descriptor.astype(np.float64)))
    if abs(norm - 1.0) > _NORM_TOL:
        raise InvalidRecord(fid, "descriptor", f"must be L2-normalised, norm is {norm:.6f}")
    centres = _array(fid, "centres", record.centres, np.float16, (config.num_centres, config.centre_dim))
    centre_xyz = _array(fid, "centre_xyz", record.centre_xyz, np.float32, (config.num_centres, 3))
    points = _array(fid, "points", record.points, np.float16, (-1, POINT_CHANNELS))
    if points.shape[0] > config.max_points:
        raise InvalidRecord(fid, "points", f"{points.shape[0]} points, the map allows {config.max_points}")
    timestamp = record.timestamp
    if timestamp is not None:
        if isinstance(timestamp, bool) or not isinstance(timestamp, (int, float, np.floating, np.integer)):
            raise InvalidRecord(fid, "timestamp", "must be a number of seconds or None")
        timestamp = float(timestamp)
        if not math.isfinite(timestamp):
            raise InvalidRecord(fid, "timestamp", "must be finite")
    keypoints = _check_keypoints(fid, record.keypoints, config, map_name)
    return FrameRecord(
        frame_id=fid,
        pose=pose,
        intrinsics=intrinsics,
        model_fingerprint=record.model_fingerprint,
        descriptor=descriptor,
        centres=centres,
        centre_xyz=centre_xyz,
        points=points,
        timestamp=timestamp,
        keypoints=keypoints,
    )


def require_unique_ids(records: list[FrameRecord]) -> None:
    """Raise `InvalidRecord` when a batch names a frame id twice (one version holds each id once)."""
    seen: set[str] = set()
    for record in records:
        if record.frame_id in seen:
            raise InvalidRecord(record.frame_id, "frame_id", "appears twice in one batch")
        seen.add(record.frame_id)
