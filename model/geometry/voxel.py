"""Voxel-grid downsampling and fixing a cloud to the network's exact point count."""

from __future__ import annotations

import numpy as np

from model.geometry.errors import GeometryError, TooLittleGeometryError


def voxel_keys(xyz: np.ndarray, voxel_size: float) -> np.ndarray:
    """One int64 key per point naming its voxel: xyz [N x 3] float -> keys [N] int64.

    Keys are only comparable within one call (they are offset by the cloud's own minimum corner,
    which keeps them compact and collision-free without a hash).
    """
    if not np.isfinite(voxel_size) or voxel_size <= 0:
        raise GeometryError(f"voxel_size must be a positive number of metres, got {voxel_size}")
    if xyz.shape[0] == 0:
        return np.empty(0, dtype=np.int64)
    # Axis-major copy: the per-axis floor/min/max then run over contiguous memory (8x faster than [N x 3]).
    # float32 keeps integer cell numbers exact only below 2^23; camera-frame clouds stay far below it.
    dtype = np.float32 if xyz.dtype == np.float32 and np.abs(xyz).max() / voxel_size < 2.0**22 else np.float64
    scaled = np.array(xyz.T, dtype=dtype, order="C")
    scaled *= dtype(1.0 / voxel_size)
    np.floor(scaled, out=scaled)
    scaled -= scaled.min(axis=1, keepdims=True)
    dims = scaled.max(axis=1) + 1.0
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0**62:
        raise GeometryError(f"cloud extent {np.ptp(xyz, axis=0)} m is too large for voxels of {voxel_size} m")
    cells = scaled.astype(np.int64)
    return (cells[0] * int(dims[1]) + cells[1]) * int(dims[2]) + cells[2]


# Up to this many cells (bytes of a bool grid), occupancy is marked in a dense grid instead of sorting
# the keys: O(N) instead of O(N log N), and a VGA frame's grid at ~3 cm has well under a million cells.
_DENSE_GRID_MAX_CELLS = 1 << 23


def _voxel_groups(keys: np.ndarray) -> tuple[np.ndarray, int]:
    """(group [N] int64, M): each key's rank among the M distinct keys of keys [N] int64 (ascending)."""
    span = int(keys.max()) + 1
    if span <= max(_DENSE_GRID_MAX_CELLS, 8 * keys.shape[0]):
        occupied = np.zeros(span, dtype=bool)
        occupied[keys] = True
        cells = np.flatnonzero(occupied)
        rank = np.empty(span, dtype=np.int64)
        rank[cells] = np.arange(cells.shape[0])
        return rank[keys], int(cells.shape[0])
    order = np.argsort(keys)
    sorted_keys = keys[order]
    is_first = np.empty(sorted_keys.shape[0], dtype=bool)
    is_first[0] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=is_first[1:])
    group = np.empty(keys.shape[0], dtype=np.int64)
    group[order] = np.cumsum(is_first) - 1
    return group, int(group[order[-1]]) + 1


def count_voxels(xyz: np.ndarray, voxel_size: float) -> int:
    """Number of occupied voxels of xyz [N x 3] at voxel_size metres (cheaper than downsampling)."""
    keys = voxel_keys(xyz, voxel_size)
    if keys.shape[0] == 0:
        return 0
    span = int(keys.max()) + 1
    if span <= max(_DENSE_GRID_MAX_CELLS, 8 * keys.shape[0]):
        occupied = np.zeros(span, dtype=bool)
        occupied[keys] = True
        return int(np.count_nonzero(occupied))
    keys = np.sort(keys)
    return int(np.count_nonzero(keys[1:] != keys[:-1])) + 1


def voxel_downsample(xyz: np.ndarray, rgb: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Replace the points of each occupied voxel by their mean position and mean colour.

    xyz [N x 3] float, rgb [N x 3] float -> (xyz [M x 3] float32, rgb [M x 3] float32), M <= N,
    ordered by voxel key (deterministic).
    """
    if xyz.ndim != 2 or xyz.shape[1] != 3 or rgb.shape != xyz.shape:
        raise GeometryError(f"need xyz and rgb of shape [N x 3], got {xyz.shape} and {rgb.shape}")
    keys = voxel_keys(xyz, voxel_size)
    if keys.shape[0] == 0:
        return np.empty((0, 3), np.float32), np.empty((0, 3), np.float32)
    group, num_voxels = _voxel_groups(keys)
    # bincount accumulates in input order and in float64, so the means do not depend on which
    # (unstable, platform-specific) sort numpy used, only on the input.
    counts = np.bincount(group, minlength=num_voxels).astype(np.float64)
    out_xyz = np.empty((num_voxels, 3), dtype=np.float32)
    out_rgb = np.empty((num_voxels, 3), dtype=np.float32)
    for c in range(3):
        out_xyz[:, c] = np.bincount(group, weights=xyz[:, c], minlength=num_voxels) / counts
        out_rgb[:, c] = np.bincount(group, weights=rgb[:, c], minlength=num_voxels) / counts
    return out_xyz, out_rgb


def fixed_count_indices(
    num_points: int, n: int = 3000, rng: np.random.Generator | None = None, *, min_points: int = 300
) -> np.ndarray:
    """Indices [n] int64 into a cloud of num_points points that give exactly n points.

    More than n: a random subset without replacement. Fewer: every point, plus repeats spread as evenly
    as possible (each point appears q or q+1 times) so that no point is over-weighted by pooling.
    Fewer than min_points: TooLittleGeometryError.
    """
    if n <= 0:
        raise GeometryError(f"the target point count must be positive, got {n}")
    if num_points < min_points:
        raise TooLittleGeometryError(
            f"too little geometry: {num_points} points after downsampling, at least {min_points} needed"
        )
    if num_points == 0:
        raise TooLittleGeometryError("too little geometry: 0 points")
    rng = np.random.default_rng(0) if rng is None else rng
    if num_points >= n:
        return rng.choice(num_points, size=n, replace=False).astype(np.int64)
    whole, rest = divmod(n, num_points)
    repeats = np.tile(np.arange(num_points, dtype=np.int64), whole)
    extra = rng.choice(num_points, size=rest, replace=False).astype(np.int64)
    return np.concatenate([repeats, extra])


def fix_point_count(
    xyz: np.ndarray,
    rgb: np.ndarray,
    n: int = 3000,
    rng: np.random.Generator | None = None,
    *,
    min_points: int = 300,
) -> tuple[np.ndarray, np.ndarray]:
    """Bring a cloud to exactly n points (see fixed_count_indices).

    xyz [N x 3], rgb [N x 3] -> (xyz [n x 3], rgb [n x 3]) of the input dtypes.
    Raises TooLittleGeometryError ("too little geometry", with the counts) when N < min_points.
    """
    if xyz.shape[0] != rgb.shape[0]:
        raise GeometryError(f"xyz and rgb differ in length: {xyz.shape[0]} vs {rgb.shape[0]}")
    idx = fixed_count_indices(xyz.shape[0], n, rng, min_points=min_points)
    return xyz[idx], rgb[idx]
