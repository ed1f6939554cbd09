"""kNN tables against brute force, with the point itself dropped."""

from __future__ import annotations

from contextlib import nullcontext

import numpy as np
import pytest

from model.geometry import fastgeom
from model.geometry.errors import GeometryError
from model.geometry.knn import knn_table, nearest


def _brute(query: np.ndarray, reference: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(indices, distances) [M x (k+1)] of the k+1 nearest by a full stable sort."""
    d = np.linalg.norm(query[:, None, :] - reference[None, :, :], axis=2)
    order = np.argsort(d, axis=1, kind="stable")[:, : k + 1]
    return order, np.take_along_axis(d, order, axis=1)


@pytest.mark.parametrize(("m", "n", "k"), [(800, 3000, 98), (300, 800, 50), (100, 300, 20), (20, 40, 10)])
def test_matches_brute_force_self_dropped(m: int, n: int, k: int) -> None:
    rng = np.random.default_rng(m + n)
    reference = rng.normal(size=(n, 3)) * [1.0, 1.0, 0.1]
    query_idx = rng.choice(n, size=m, replace=False)
    query = reference[query_idx]
    table = knn_table(query, reference, k, query_indices=query_idx)
    assert table.shape == (m, k) and table.dtype == np.int64
    ref_idx, ref_dist = _brute(query, reference, k)
    assert (ref_idx[:, 0] == query_idx).all()  # the first is the point itself ...
    assert not (table == query_idx[:, None]).any()  # ... and it is gone
    assert np.array_equal(table, ref_idx[:, 1:])
    ours_dist = np.linalg.norm(reference[table] - query[:, None, :], axis=2)
    np.testing.assert_allclose(ours_dist, ref_dist[:, 1:], atol=1e-12)
    assert (np.diff(ours_dist, axis=1) >= 0).all()
    # Without the indices, the first column is dropped, which here is the same.
    assert np.array_equal(knn_table(query, reference, k), table)


@pytest.mark.parametrize("n", [60, 3000])
def test_duplicates_never_list_the_point_itself(n: int) -> None:
    rng = np.random.default_rng(5)
    base = rng.normal(size=(n // 3, 3))
    reference = np.concatenate([base, base, base])  # every point three times
    query_idx = np.arange(0, n, 7)
    table = knn_table(reference[query_idx], reference, 10, query_indices=query_idx)
    assert not (table == query_idx[:, None]).any()
    d = np.linalg.norm(reference[table] - reference[query_idx][:, None, :], axis=2)
    assert np.allclose(d[:, :2], 0.0)  # its two copies come first
    assert (np.diff(d, axis=1) >= -1e-12).all()


def test_bad_input() -> None:
    pts = np.zeros((10, 3))
    with pytest.raises(GeometryError):
        knn_table(pts, pts, 10)
    with pytest.raises(GeometryError):
        knn_table(pts, pts[:, :2], 3)
    with pytest.raises(GeometryError):
        knn_table(pts, pts, 3, query_indices=np.arange(9))


def _tied_cloud(n: int, seed: int) -> np.ndarray:
    """Points on an integer grid with a third repeated: exact distance ties everywhere."""
    rng = np.random.default_rng(seed)
    grid = rng.integers(0, 12, size=(n - n // 3, 3)).astype(np.float64) * [0.05, 0.05, 0.02]
    return np.concatenate([grid, grid[: n // 3]])


def _by_key(query: np.ndarray, reference: np.ndarray, k: int, skip: np.ndarray | None) -> np.ndarray:
    """The defining order, by brute force: the k first by (((dx^2 + dy^2) + dz^2), index)."""
    diff = reference[None, :, :] - query[:, None, :]
    dist = (diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]) + diff[..., 2] * diff[..., 2]
    if skip is not None:
        dist[np.arange(len(query)), skip] = np.inf
    index = np.arange(reference.shape[0])
    return np.stack([np.lexsort((index, row))[:k] for row in dist])


@pytest.mark.parametrize(("m", "n"), [(800, 3000), (800, 800), (300, 800)])
@pytest.mark.parametrize("tied", [False, True])
@pytest.mark.parametrize("own", [False, True])
def test_both_paths_give_the_defining_order_and_narrow_tables_are_prefixes(
    m: int, n: int, tied: bool, own: bool
) -> None:
    # Grids with repeats tie distances exactly everywhere: the compiled kernel and numpy must still give
    # the same table, the (distance, index) order, so a narrow table is the wide one's first columns.
    rng = np.random.default_rng(m + n)
    reference = _tied_cloud(n, n) if tied else rng.normal(size=(n, 3)) * [1.0, 1.0, 0.1]
    query_idx = rng.choice(n, size=m, replace=False)
    indices = query_idx if own else None
    query = reference[query_idx]
    want = _by_key(query, reference, 99, query_idx) if own else _by_key(query, reference, 99, None)[:, 1:]
    tables = {}
    for numpy_only in (False, True):
        with fastgeom.numpy_only() if numpy_only else nullcontext():
            full = knn_table(query, reference, 98, query_indices=indices)
            narrow = knn_table(query, reference, 16, query_indices=indices)
        assert narrow.shape == (m, 16) and narrow.flags.c_contiguous
        np.testing.assert_array_equal(full, want[:, :98])
        np.testing.assert_array_equal(narrow, full[:, :16])
        tables[numpy_only] = full
    np.testing.assert_array_equal(tables[False], tables[True])


def test_nearest_on_exact_ties_at_the_boundary_is_the_defining_order_in_numpy() -> None:
    # Every query has many references at exactly its k-th distance (a cube's corners and faces): the
    # k-d tree's candidates alone cannot decide which ones are kept, the radius completion must.
    grid = np.stack(np.meshgrid(*[np.arange(-3, 4)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.25
    query = np.zeros((1, 3)) + [[0.0, 0.0, 0.0]]
    with fastgeom.numpy_only():
        for k in (1, 7, 8, 19, 27):
            nbr, dist = nearest(query, grid, k)
            np.testing.assert_array_equal(nbr, _by_key(query, grid, k, None))
            assert (np.diff(dist, axis=1) >= 0).all()
