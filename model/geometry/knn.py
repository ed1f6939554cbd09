"""k-nearest-neighbour tables with the point itself left out (the authors' ``knn(K+1)[:, 1:]``).

Every table has one right answer on every machine: neighbours ordered by (squared distance, index),
the distance ((dx^2 + dy^2) + dz^2) in float64. The compiled kernel (fastgeom.knn) computes exactly
that; the numpy path takes candidates from scipy's k-d tree and re-sorts them by that key (nearest()).
So both paths give the same indices, exact distance ties included, whatever BLAS or CPU they run on,
and a narrower table is the first columns of a wider one.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from model.geometry import fastgeom
from model.geometry.errors import GeometryError

# The tree's own distance arithmetic can differ from ours by a few ulp; a row whose k-th distance is
# within this relative margin of the farthest candidate the tree returned may have an equally near
# point the tree left out, and is completed by a radius search (rare: exact ties at the boundary).
_BOUNDARY_MARGIN = 1e-9


def _squared(query: np.ndarray, reference: np.ndarray, nbr: np.ndarray) -> np.ndarray:
    """[M x w] ((dx^2 + dy^2) + dz^2) from each query [M x 3] to its reference rows nbr [M x w]."""
    diff = reference[nbr] - query[:, None, :]
    diff *= diff
    return (diff[..., 0] + diff[..., 1]) + diff[..., 2]


def _first_by_key(dist: np.ndarray, nbr: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The first k columns of each row of (dist, nbr) [M x w] in (distance, index) order."""
    order = np.lexsort((nbr, dist), axis=-1)[:, :k]
    return np.take_along_axis(nbr, order, axis=1), np.take_along_axis(dist, order, axis=1)


def _numpy_nearest(
    query: np.ndarray, reference: np.ndarray, k: int, skip: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """fastgeom.knn's contract in numpy: the tree's k+2 nearest, re-sorted by (distance, index)."""
    m, total = query.shape[0], reference.shape[0]
    tree = cKDTree(reference)
    width = min(k + 2, total)
    nbr = tree.query(query, k=width)[1].reshape(m, width).astype(np.int64)
    dist = _squared(query, reference, nbr)
    # Every point the tree did not return is at least as far as its last candidate (up to rounding).
    bound = dist.max(axis=1)
    if skip is not None:
        dist[nbr == skip[:, None]] = np.inf
    nbr, dist = _first_by_key(dist, nbr, k)
    unsure = np.flatnonzero(dist[:, -1] >= bound * (1.0 - _BOUNDARY_MARGIN)) if width < total else []
    for r in unsure:
        radius = np.sqrt(dist[r, -1]) * (1.0 + _BOUNDARY_MARGIN) + 1e-300
        near = np.asarray(tree.query_ball_point(query[r], radius), dtype=np.int64)
        d = _squared(query[r : r + 1], reference, near[None, :])
        if skip is not None:
            d[near[None, :] == skip[r]] = np.inf
        nbr[r], dist[r] = (a[0] for a in _first_by_key(d, near[None, :], k))
    return np.ascontiguousarray(nbr), np.ascontiguousarray(dist)


def nearest(
    query: np.ndarray, reference: np.ndarray, k: int, skip: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The k nearest reference [N x 3] points of each query [M x 3] (float64): indices [M x k] int64
    and squared distances [M x k] float64, rows ascending by (distance, index).

    skip [M] int64 names one reference index per query to leave out, or None. The compiled kernel
    when it is in use, else numpy; both give the same result.
    """
    if fastgeom.enabled():
        return fastgeom.knn(query, reference, k, skip=skip)
    return _numpy_nearest(query, reference, k, skip)


def knn_table(
    query: np.ndarray,
    reference: np.ndarray,
    k: int,
    query_indices: np.ndarray | None = None,
) -> np.ndarray:
    """Indices [M x k] int64 into reference [N x 3] of the k nearest neighbours of each query [M x 3].

    Rows are sorted by (distance, index). With query_indices [M] (query = reference[query_indices]) the
    point's own index is left out; without it the first of the K+1 nearest is dropped, as the authors
    do. Naming the indices keeps "a point is never its own neighbour" true even when the cloud holds
    repeated points. Each table is the first k columns of the wider ones.
    """
    if query.ndim != 2 or query.shape[1] != 3 or reference.ndim != 2 or reference.shape[1] != 3:
        raise GeometryError(
            f"query and reference must be [M x 3] and [N x 3], got {query.shape}, {reference.shape}"
        )
    if not 0 < k < reference.shape[0]:
        raise GeometryError(
            f"need 0 < k < {reference.shape[0]} reference points for a self-free table, got k={k}"
        )
    m = query.shape[0]
    query = np.ascontiguousarray(query, dtype=np.float64)
    reference = np.ascontiguousarray(reference, dtype=np.float64)
    if query_indices is None:
        return np.ascontiguousarray(nearest(query, reference, k + 1)[0][:, 1:])
    query_indices = np.asarray(query_indices, dtype=np.int64)
    if query_indices.shape != (m,):
        raise GeometryError(f"query_indices must be [{m}], got shape {query_indices.shape}")
    return nearest(query, reference, k, skip=query_indices)[0]
