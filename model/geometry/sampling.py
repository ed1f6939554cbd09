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
    # Centred float64 so that |p|^2 - 2 p.q + |q|^2 keeps sub-millimetre precision. Written as one
    # product [q, |q|^2, 1] . [-2p, 1, |p|^2]^T, each step is three numpy calls (dot, minimum, argmax),
    # which is what makes a pure numpy loop fast enough; the [5 x N] layout makes the dot a
    # contiguous vector-matrix product (twice as fast as matrix-vector on [N x 5]).
    points = xyz.astype(np.float64)
    points -= points.mean(axis=0)
    sq = np.einsum("ni,ni->n", points, points)[:, None]
    if fastgeom.enabled():
        # The same loop in C, with the same distance arithmetic (one call instead of n steps).
        return fastgeom.fps(points, sq[:, 0], n)
    ones = np.ones((total, 1))
    columns = np.ascontiguousarray(np.concatenate([-2.0 * points, ones, sq], axis=1).T)
    rows = np.concatenate([points, sq, ones], axis=1)
    min_dist = np.full(total, np.inf)
    dist = np.empty(total)
    chosen = np.empty(n, dtype=np.int64)
    current = 0
    for i in range(n):
        chosen[i] = current
        np.dot(rows[current], columns, out=dist)
        np.minimum(min_dist, dist, out=min_dist)
        current = int(min_dist.argmax())
    return chosen
