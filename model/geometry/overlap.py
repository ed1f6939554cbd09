"""How much two posed frames see of the same space: world voxel sets and their overlap ratios (spec 6, 11.7).

A frame's voxel set is the set of 0.05 m world-frame voxels its valid depth points fall in (spec 11.1:
frames come from depth, so this replaces the authors' frustum crop of a scene mesh). Voxel sets are
sorted unique int64 keys, which makes every ratio a merge-free binary search.

Ratios, for voxel sets A and B:
  iou                   |A & B| / |A | B|            (the paper's keyframe test)
  intersection_over_max |A & B| / max(|A|, |B|)      (the authors' code's keyframe test)
  coverage(A, B)        |A & B| / |A|                (asymmetric: how much of A is in B; positives/negatives)
"""

from __future__ import annotations

import numpy as np

from model.geometry.errors import GeometryError, InvalidPoseError
from model.geometry.frame import Intrinsics

OVERLAP_VOXEL = 0.05

# 21 bits per axis, offset to be non-negative: +-2^20 cells of 0.05 m is +-52 km around the map origin.
_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


def _check_pose(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R [3 x 3], t [3]) float64 of a finite 4x4 camera->world pose, or InvalidPoseError."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise InvalidPoseError(f"pose must be a finite 4x4 matrix, got shape {pose.shape}")
    return pose[:3, :3], pose[:3, 3]


def world_voxel_keys(xyz_world: np.ndarray, voxel: float = OVERLAP_VOXEL) -> np.ndarray:
    """Global voxel keys [N] int64 of world points xyz_world [N x 3] (comparable across frames).

    The key packs the integer cell (floor(x / voxel), floor(y / voxel), floor(z / voxel)) into 3 x 21
    bits, so sorting keys sorts cells lexicographically by (x, y, z).
    """
    if not np.isfinite(voxel) or voxel <= 0:
        raise GeometryError(f"voxel must be a positive number of metres, got {voxel}")
    cells = np.floor(np.asarray(xyz_world, dtype=np.float64) / voxel).astype(np.int64)
    if cells.size and (cells.min() < -_OFFSET or cells.max() >= _OFFSET):
        raise GeometryError(f"points lie beyond +-{_OFFSET * voxel:.0f} m of the map origin")
    cells += _OFFSET
    return (cells[:, 0] << (2 * _BITS)) | (cells[:, 1] << _BITS) | cells[:, 2]


def voxel_centres(keys: np.ndarray, voxel: float = OVERLAP_VOXEL) -> np.ndarray:
    """World centres [M x 3] float64 of the voxels named by keys [M] int64 (inverse of world_voxel_keys)."""
    keys = np.asarray(keys, dtype=np.int64)
    cells = np.stack([(keys >> (2 * _BITS)) & _MASK, (keys >> _BITS) & _MASK, keys & _MASK], axis=1) - _OFFSET
    return (cells.astype(np.float64) + 0.5) * voxel


def frame_voxels(xyz_cam: np.ndarray, pose: np.ndarray, voxel: float = OVERLAP_VOXEL) -> np.ndarray:
    """Sorted unique int64 keys of the world voxels holding a frame's points.

    xyz_cam [N x 3] camera-frame points (e.g. CameraPoints.xyz, already free of invalid depth);
    pose [4 x 4] camera->world.
    """
    xyz_cam = np.asarray(xyz_cam)
    if xyz_cam.ndim != 2 or xyz_cam.shape[1] != 3:
        raise GeometryError(f"xyz_cam must be [N x 3], got shape {xyz_cam.shape}")
    rotation, translation = _check_pose(pose)
    world = xyz_cam.astype(np.float64) @ rotation.T + translation
    return np.unique(world_voxel_keys(world, voxel))


def _check_set(keys: np.ndarray, name: str) -> np.ndarray:
    """keys as int64, or GeometryError when not strictly increasing (the ratios rely on it)."""
    keys = np.asarray(keys, dtype=np.int64)
    if keys.ndim != 1 or (keys.size > 1 and not bool(np.all(keys[1:] > keys[:-1]))):
        raise GeometryError(f"{name} must be a sorted 1-D array of unique voxel keys (see frame_voxels)")
    return keys


def intersection_size(a: np.ndarray, b: np.ndarray) -> int:
    """|a & b| of two sorted unique key arrays a [n], b [m]; O(min(n, m) log max(n, m))."""
    a, b = _check_set(a, "a"), _check_set(b, "b")
    if a.size == 0 or b.size == 0:
        return 0
    if a.size > b.size:
        a, b = b, a
    pos = np.minimum(np.searchsorted(b, a), b.size - 1)
    return int(np.count_nonzero(b[pos] == a))


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """|a & b| / |a | b| of sorted unique key arrays; 0 when both are empty."""
    inter = intersection_size(a, b)
    union = len(a) + len(b) - inter
    return inter / union if union else 0.0


def intersection_over_max(a: np.ndarray, b: np.ndarray) -> float:
    """|a & b| / max(|a|, |b|) of sorted unique key arrays (the authors' keyframe test); 0 if both empty."""
    largest = max(len(a), len(b))
    return intersection_size(a, b) / largest if largest else 0.0


def coverage(a: np.ndarray, b: np.ndarray) -> float:
    """|a & b| / |a|: the share of a's voxels that b holds too (asymmetric); 0 when a is empty."""
    return intersection_size(a, b) / len(a) if len(a) else 0.0


def observed_by(
    centres_world: np.ndarray,
    pose: np.ndarray,
    intrinsics: Intrinsics,
    depth_metres: np.ndarray,
    tol: float = 0.1,
) -> np.ndarray:
    """Mask [M] bool: which world points (e.g. another frame's voxel centres) this frame actually observes.

    centres_world [M x 3] metres; pose [4 x 4] camera->world of the observing frame; intrinsics of its
    depth image; depth_metres [H x W] float metres (0, NaN or inf = no measurement). A point is observed
    when it lies in front of the camera, projects (nearest pixel) inside the image onto a valid depth d,
    and its own depth z agrees with it: |z - d| <= tol. So a point hidden behind the observed surface
    (z > d + tol, occluded) and a point in the free space in front of it (z < d - tol, where the frame
    sees through it, so whatever was there is gone) both count as not observed.

    tol: 0.1 m by default, two 0.05 m voxels: a voxel centre lies up to 0.043 m from the surface points
    it holds, and consumer depth noise and pose error add a few centimetres at 3-4 m.
    """
    centres_world = np.asarray(centres_world, dtype=np.float64)
    if centres_world.ndim != 2 or centres_world.shape[1] != 3:
        raise GeometryError(f"centres_world must be [M x 3], got shape {centres_world.shape}")
    depth_metres = np.asarray(depth_metres)
    if depth_metres.ndim != 2:
        raise GeometryError(f"depth_metres must be an [H x W] image, got shape {depth_metres.shape}")
    if not tol >= 0:
        raise GeometryError(f"tol must be a non-negative number of metres, got {tol}")
    rotation, translation = _check_pose(pose)
    # World -> camera: R^T (x - t), written row-wise as (x - t) R.
    cam = (centres_world - translation) @ rotation
    z = cam[:, 2]
    in_front = z > 1e-6
    safe_z = np.where(in_front, z, 1.0)
    u = np.floor(intrinsics.fx * cam[:, 0] / safe_z + intrinsics.cx + 0.5)
    v = np.floor(intrinsics.fy * cam[:, 1] / safe_z + intrinsics.cy + 0.5)
    height, width = depth_metres.shape
    inside = in_front & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    observed = np.zeros(centres_world.shape[0], dtype=bool)
    idx = np.flatnonzero(inside)
    d = depth_metres[v[idx].astype(np.int64), u[idx].astype(np.int64)].astype(np.float64)
    valid = np.isfinite(d) & (d > 0)
    observed[idx] = valid & (np.abs(z[idx] - np.where(valid, d, 0.0)) <= tol)
    return observed


def visible_fraction(
    keys: np.ndarray,
    pose: np.ndarray,
    intrinsics: Intrinsics,
    depth_metres: np.ndarray,
    voxel: float = OVERLAP_VOXEL,
    tol: float = 0.1,
) -> float:
    """Share of the voxels keys [M] (e.g. frame j's frame_voxels) that the frame (pose, intrinsics,
    depth_metres [H x W]) observes, per observed_by: a visibility-aware coverage(j -> i). 0 when empty."""
    keys = np.asarray(keys, dtype=np.int64)
    if keys.size == 0:
        return 0.0
    mask = observed_by(voxel_centres(keys, voxel), pose, intrinsics, depth_metres, tol)
    return float(np.count_nonzero(mask)) / keys.size


# 3 x 3 x 3 neighbourhood offsets of a packed key (cells are packed as x << 42 | y << 21 | z).
_NEIGHBOURS = np.array(
    [(dx << (2 * _BITS)) + (dy << _BITS) + dz for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)],
    dtype=np.int64,
)


def shared_view(
    query_world: np.ndarray, frames_world: list[np.ndarray], voxel: float = OVERLAP_VOXEL
) -> np.ndarray:
    """Share [N] float64 of the query's points that each of N frames holds a point near: a point counts
    for frame k when one of frame k's points falls in its voxel or one of the 26 around it (within
    `voxel` metres always, 2 sqrt(3) voxel at most).

    query_world [P x 3], frames_world N arrays [P_k x 3]: world (map) points, e.g. a query's points under
    its estimated pose and the stored points of retrieved frames under their poses. The coverage of
    the query by each frame, estimated from sparse points rather than voxel sets of full depth (which
    the map does not store); 0 for an empty query. One sorted pass over all frames' voxels: a bit mask of
    the frames (64 per pass) holding each voxel, looked up for the query's 27 neighbour keys.
    """
    query_world = np.asarray(query_world, dtype=np.float64)
    if query_world.ndim != 2 or query_world.shape[1] != 3:
        raise GeometryError(f"query_world must be [P x 3], got shape {query_world.shape}")
    out = np.zeros(len(frames_world))
    if not len(query_world) or not frames_world:
        return out
    near = (world_voxel_keys(query_world, voxel)[:, None] + _NEIGHBOURS).ravel()  # [P * 27]
    for start in range(0, len(frames_world), 64):
        chunk = [np.asarray(p, dtype=np.float64) for p in frames_world[start : start + 64]]
        for k, pts in enumerate(chunk):
            if pts.ndim != 2 or pts.shape[1] != 3:
                raise GeometryError(f"frames_world[{start + k}] must be [P x 3], got shape {pts.shape}")
        sizes = [len(p) for p in chunk]
        if not sum(sizes):
            continue
        keys = world_voxel_keys(np.concatenate(chunk), voxel)
        bits = np.repeat(np.left_shift(np.uint64(1), np.arange(len(chunk), dtype=np.uint64)), sizes)
        order = np.argsort(keys)
        keys, bits = keys[order], bits[order]
        first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        unique_keys, masks = keys[first], np.bitwise_or.reduceat(bits, first)
        pos = np.minimum(np.searchsorted(unique_keys, near), unique_keys.size - 1)
        found = np.where(unique_keys[pos] == near, masks[pos], np.uint64(0)).reshape(-1, _NEIGHBOURS.size)
        seen = np.bitwise_or.reduce(found, axis=1)  # [P]: the frames holding a point near each query point
        for k in range(len(chunk)):
            out[start + k] = np.count_nonzero(seen & np.uint64(1 << k)) / len(query_world)
    return out
