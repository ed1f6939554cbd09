"""k-nearest-neighbour tables with the point itself left out (the authors' ``knn(K+1)[:, 1:]``)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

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
    query: np.ndarray, reference: np.ndarray, k: int, query_indices: np.ndarray | None = None
) -> np.ndarray:
    """Indices [M x k] int64 into reference [N x 3] of the k nearest neighbours of each query [M x 3].

    Rows are sorted by ascending distance. The K+1 nearest are looked up and one is dropped:
    with query_indices [M] (query = reference[query_indices]) the point's own index is removed, or
    the farthest when the point itself is not among them (a duplicate of it is); without it the first
    column is dropped, as the authors do. Naming the indices keeps "a point is never its own neighbour"
    true even when the cloud holds repeated points, whose distance ties make the first column arbitrary.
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
    if m * reference.shape[0] <= _DENSE_MAX_PAIRS:
        return _dense_knn(query, reference, k, query_indices).astype(np.int64, copy=False)
    _, nbr = cKDTree(reference).query(query, k=k + 1)
    nbr = nbr.reshape(m, k + 1).astype(np.int64)
    if query_indices is None:
        return np.ascontiguousarray(nbr[:, 1:])
    is_self = nbr == query_indices[:, None]
    # Rows that do not contain their own index drop their last (farthest) column instead.
    is_self[~is_self.any(axis=1), k] = True
    return nbr[~is_self].reshape(m, k)
