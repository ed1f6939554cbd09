"""What a viewer draws of one map version: the camera trajectory and a subsampled cloud in map coordinates.

Both derive from an immutable `MapView`, so each is computed once per version and kept while that view
lives (weak-keyed: a commit swaps the map's view and the old entries go with it). Reading the
trajectory is one scan of the pose and timestamp columns; the cloud reads the stored points of at most
`MAX_CLOUD_FRAMES` frames spread evenly along the trajectory, so both stay cheap on large maps.
"""

from __future__ import annotations

import math
import threading
import weakref
from dataclasses import dataclass

import numpy as np

from index import MapView

# Frames whose stored points the cloud reads: ~54 KB each (3000 points x 9 float16), read and digest-
# checked again after every commit, so their number bounds the cost whatever the map's size (see
# docs/viewer.md for the figures); a larger budget takes more points of the same frames. Neighbouring
# frames of a trajectory see much the same surfaces, so a few dozen spread along it show what it saw.
MAX_CLOUD_FRAMES = 32
# Budgets cached per view: a viewer asks for one or two.
_BUDGETS_KEPT = 4


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Every frame of one version, ordered by timestamp (frames without one last, by id).

    poses [N x 16] float64, row-major 4x4 camera->map, metres, OpenCV camera axes.
    """

    version: int
    frame_ids: tuple[str, ...]
    poses: np.ndarray
    timestamps: tuple[float | None, ...]


@dataclass(frozen=True, eq=False)
class MapCloud:
    """Points of the map in map coordinates: xyz [M x 3] float32 metres, rgb [M x 3] uint8."""

    version: int
    xyz: np.ndarray
    rgb: np.ndarray
    frames_sampled: int

    def to_bytes(self) -> bytes:
        """The wire form: xyz as little-endian float32 [M x 3], then rgb uint8 [M x 3] (15 bytes a point)."""
        return self.xyz.astype("<f4", copy=False).tobytes() + self.rgb.tobytes()


_lock = threading.Lock()
_trajectories: weakref.WeakKeyDictionary[MapView, Trajectory] = weakref.WeakKeyDictionary()
_clouds: weakref.WeakKeyDictionary[MapView, dict[int, MapCloud]] = weakref.WeakKeyDictionary()


def trajectory_of(view: MapView) -> Trajectory:
    """The trajectory of `view`'s version (computed on the first call for that view)."""
    with _lock:
        cached = _trajectories.get(view)
    if cached is not None:
        return cached
    poses = view.all_poses()
    missing = np.fromiter((t is None for t in poses.timestamps), dtype=bool, count=len(poses.timestamps))
    stamps = np.fromiter((t or 0.0 for t in poses.timestamps), dtype=np.float64, count=len(poses.timestamps))
    ids = np.asarray(poses.frame_ids, dtype=str) if poses.frame_ids else np.zeros(0, dtype=str)
    order = np.lexsort((ids, stamps, missing))
    flat = np.ascontiguousarray(poses.poses.reshape(-1, 16)[order])
    flat.setflags(write=False)
    out = Trajectory(
        version=view.version,
        frame_ids=tuple(poses.frame_ids[i] for i in order),
        poses=flat,
        timestamps=tuple(poses.timestamps[i] for i in order),
    )
    with _lock:
        _trajectories[view] = out
    return out


def cloud_of(view: MapView, max_points: int) -> MapCloud:
    """At most `max_points` stored points of `view`'s version, in map coordinates.

    The frames read are evenly spaced along the trajectory; each gives an evenly strided share of its
    points, and the union is thinned evenly to the budget. Deterministic for a version and budget.
    """
    if max_points < 1:
        raise ValueError("max_points must be >= 1")
    with _lock:
        cached = _clouds.get(view, {}).get(max_points)
    if cached is not None:
        return cached
    trajectory = trajectory_of(view)
    n = len(trajectory.frame_ids)
    xyz = np.zeros((0, 3), dtype=np.float32)
    rgb = np.zeros((0, 3), dtype=np.uint8)
    picked: list[str] = []
    if n:
        wanted = min(n, MAX_CLOUD_FRAMES, max_points)
        positions = np.unique(np.linspace(0, n - 1, wanted).round().astype(np.int64))
        picked = [trajectory.frame_ids[i] for i in positions]
        geometry = view.fetch_geometry(picked)
        share = math.ceil(max_points / len(picked))
        parts_xyz, parts_rgb = [], []
        for pose, points in zip(geometry.poses, geometry.points, strict=True):
            if len(points) == 0:
                continue
            step = max(1, len(points) // share)
            sample = np.asarray(points[::step][:share], dtype=np.float32)
            sample = sample[np.isfinite(sample).all(axis=1)]
            parts_xyz.append(
                sample[:, :3] @ pose[:3, :3].T.astype(np.float32) + pose[:3, 3].astype(np.float32)
            )
            parts_rgb.append(np.clip(sample[:, 6:9] * 255.0 + 0.5, 0, 255).astype(np.uint8))
        if parts_xyz:
            xyz = np.concatenate(parts_xyz)
            rgb = np.concatenate(parts_rgb)
        if len(xyz) > max_points:
            keep = np.linspace(0, len(xyz) - 1, max_points).round().astype(np.int64)
            xyz, rgb = xyz[keep], rgb[keep]
    out = MapCloud(
        version=view.version,
        xyz=np.ascontiguousarray(xyz, dtype=np.float32),
        rgb=np.ascontiguousarray(rgb),
        frames_sampled=len(picked),
    )
    with _lock:
        kept = _clouds.setdefault(view, {})
        if len(kept) >= _BUDGETS_KEPT:
            kept.pop(next(iter(kept)))
        kept[max_points] = out
    return out
