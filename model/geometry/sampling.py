"""Farthest point sampling (the pyramid's subsampler), with mmcv ``furthest_point_sample`` semantics."""

from __future__ import annotations

import numpy as np

from model.geometry import fastgeom
from model.geometry.errors import GeometryError


def farthest_point_sampling(xyz: np.ndarray, n: int) -> np.ndarray:
    """Indices [n] int64 into xyz [N x 3] of n points chosen by farthest point sampling.

    Starts at index 0; each next point is the one whose distance to the already chosen set (a running
    minimum of squared distances) is largest, the first such index on ties. Uses xyz only.
    """
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise GeometryError(f"xyz must be [N x 3], got shape {xyz.shape}")
    total = xyz.shape[0]
    if not 0 < n <= total:
        raise GeometryError(f"cannot sample {n} points from {total}")
    # Direct differences ((dx^2 + dy^2) + dz^2), element-wise: IEEE-754 rounds each ufunc's result the
    # same way on every machine, so this loop and the compiled kernel (which does the same operations)
    # agree bit for bit whatever BLAS numpy uses, ties included. Axis-major rows keep each ufunc on a
    # contiguous array.
    points = np.ascontiguousarray(xyz, dtype=np.float64)
    if fastgeom.enabled():
        return fastgeom.fps(points, n)
    axes = np.ascontiguousarray(points.T)
    diff = np.empty_like(axes)
    min_dist = np.full(total, np.inf)
    dist = np.empty(total)
    chosen = np.empty(n, dtype=np.int64)
    current = 0
    for i in range(n):
        chosen[i] = current
        np.subtract(axes, points[current][:, None], out=diff)
        np.multiply(diff, diff, out=diff)
        np.add(diff[0], diff[1], out=dist)
        np.add(dist, diff[2], out=dist)
        np.minimum(min_dist, dist, out=min_dist)
        current = int(min_dist.argmax())
    return chosen
