"""k-nearest-neighbour tables with the point itself left out (the authors' ``knn(K+1)[:, 1:]``)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from model.geometry import fastgeom
from model.geometry.errors import GeometryError

# Up to this many query x reference pairs, a dense distance matrix and argpartition beat the k-d tree,
# which costs ~0.1 us per returned neighbour. Measured at the pyramid's sizes on one core: 800 x 800,
# k 98: 4.7 ms dense vs 7.4 ms tree; 800 x 3000: 13.7 ms dense vs 8.5 ms tree.
_DENSE_MAX_PAIRS = 1_000_000


def _dense_knn(query: np.ndarray, reference: np.ndarray, k: int, self_index: np.ndarray | None) -> np.ndarray:
    """[M x k] sorted nearest reference indices by brute force; self_index forces those to rank first."""
    # |r|^2 - 2 q.r orders references like |q - r|^2 for a fixed query (|q|^2 is a per-row constant).
    dist = (-2.0 * query) @ reference.T
    dist += np.einsum("ni,ni->n", reference, reference)[None, :]
    if self_index is not None:
        dist[np.arange(query.shape[0]), self_index] = -np.inf
    part = np.argpartition(dist, k, axis=1)[:, : k + 1]
    order = np.argsort(np.take_along_axis(dist, part, axis=1), axis=1)
    return np.ascontiguousarray(np.take_along_axis(part, order, axis=1)[:, 1:])


def knn_table(
    query: np.ndarray,
    reference: np.ndarray,
    k: int,
    query_indices: np.ndarray | None = None,
    prefix_of: int | None = None,
) -> np.ndarray:
    """Indices [M x k] int64 into reference [N x 3] of the k nearest neighbours of each query [M x 3].

    Rows are sorted by ascending distance. The K+1 nearest are looked up and one is dropped:
    with query_indices [M] (query = reference[query_indices]) the point's own index is removed, or
    the farthest when the point itself is not among them (a duplicate of it is); without it the first
    column is dropped, as the authors do. Naming the indices keeps "a point is never its own neighbour"
    true even when the cloud holds repeated points, whose distance ties make the first column arbitrary.

    prefix_of (K > k): the table is exactly the first k columns of the K-wide one, ties broken as there,
    for about the cost of a k-wide search (see _prefix_table).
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
    if query_indices is not None:
        query_indices = np.asarray(query_indices, dtype=np.int64)
        if query_indices.shape != (m,):
            raise GeometryError(f"query_indices must be [{m}], got shape {query_indices.shape}")
    query = np.asarray(query, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    if prefix_of is not None and prefix_of != k:
        if not k < prefix_of < reference.shape[0]:
            raise GeometryError(f"need k={k} < prefix_of={prefix_of} < {reference.shape[0]} reference points")
        return _prefix_table(query, reference, k, prefix_of, query_indices)
    dense = m * reference.shape[0] <= _DENSE_MAX_PAIRS
    rows = None
    if fastgeom.enabled():
        table, tied = _compiled_knn(query, reference, k, query_indices)
        if not tied.any():
            return table
        # Rows whose neighbours tie are recomputed with the primitive numpy uses for this table size,
        # so the table is exactly numpy's (tie-breaking included): per row for the tree, whose answer
        # for one query does not depend on the others, whole for the dense path.
        if not dense:
            rows = np.flatnonzero(tied)
    if dense:
        return _dense_knn(query, reference, k, query_indices).astype(np.int64, copy=False)
    if rows is None:
        return _tree_knn(query, reference, k, query_indices)
    table[rows] = _tree_knn(query[rows], reference, k, None if query_indices is None else query_indices[rows])
    return table


def _prefix_table(
    query: np.ndarray, reference: np.ndarray, k: int, full: int, query_indices: np.ndarray | None
) -> np.ndarray:
    """knn_table(query, reference, full, query_indices)[:, :k], computing the full width only where needed.

    A row whose k+1 nearest (k+2 without query_indices, whose first is dropped) are all apart by more
    than the tie tolerance has one right answer, which the k-wide search finds. Any other row is
    recomputed exactly as the full table computes it: per row for the tree path (the compiled kernel at
    full width, numpy's tree where that is tied), the whole table for the dense path, whose tie-breaking
    is the table's.
    """
    if not fastgeom.enabled():
        return np.ascontiguousarray(knn_table(query, reference, full, query_indices)[:, :k])
    if query_indices is not None:
        nbr, dist = fastgeom.knn(query, reference, k + 1, skip=query_indices)
        table = np.ascontiguousarray(nbr[:, :k])
    else:
        nbr, dist = fastgeom.knn(query, reference, k + 2)
        table = np.ascontiguousarray(nbr[:, 1 : k + 1])
    uncertain = (np.diff(dist, axis=1) <= fastgeom.tie_tolerance(query, dist)[:, None]).any(axis=1)
    if not uncertain.any():
        return table
    if query.shape[0] * reference.shape[0] <= _DENSE_MAX_PAIRS:
        return np.ascontiguousarray(knn_table(query, reference, full, query_indices)[:, :k])
    rows = np.flatnonzero(uncertain)
    own = None if query_indices is None else query_indices[rows]
    wide, tied = _compiled_knn(query[rows], reference, full, own)
    if tied.any():
        wide[tied] = _tree_knn(query[rows[tied]], reference, full, None if own is None else own[tied])
    table[rows] = wide[:, :k]
    return table


def _compiled_knn(
    query: np.ndarray, reference: np.ndarray, k: int, query_indices: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """knn_table's [M x k] table by the compiled kernel, and bool [M]: rows numpy might break differently.

    One neighbour more than kept is looked up to see whether the last kept one ties with the next.
    """
    if query_indices is not None:
        # Leaving the own index out of the search gives what both numpy paths keep: its k nearest others.
        width = min(k + 1, reference.shape[0] - 1)
        nbr, dist = fastgeom.knn(query, reference, width, skip=query_indices)
        return np.ascontiguousarray(nbr[:, :k]), fastgeom.tied_rows(query, nbr, dist, kept=k)
    width = min(k + 2, reference.shape[0])
    nbr, dist = fastgeom.knn(query, reference, width)
    tied = fastgeom.tied_rows(query, nbr, dist, kept=k + 1)
    # Which point is first (and dropped) is numpy's choice too when the first two are equally near.
    tied |= dist[:, 1] - dist[:, 0] <= fastgeom.tie_tolerance(query, dist)
    return np.ascontiguousarray(nbr[:, 1 : k + 1]), tied


def _tree_knn(
    query: np.ndarray, reference: np.ndarray, k: int, query_indices: np.ndarray | None
) -> np.ndarray:
    """[M x k] by cKDTree: the K+1 nearest, then the own index (or the first column) dropped."""
    m = query.shape[0]
    _, nbr = cKDTree(reference).query(query, k=k + 1)
    nbr = nbr.reshape(m, k + 1).astype(np.int64)
    if query_indices is None:
        return np.ascontiguousarray(nbr[:, 1:])
    is_self = nbr == query_indices[:, None]
    # Rows that do not contain their own index drop their last (farthest) column instead.
    is_self[~is_self.any(axis=1), k] = True
    return nbr[~is_self].reshape(m, k)
