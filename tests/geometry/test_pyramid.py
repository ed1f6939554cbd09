"""The FPS/kNN pyramid: exactly the shapes of the spec's section 2 table, nested levels, consistent tables."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.errors import GeometryError
from model.geometry.knn import knn_table
from model.geometry.pyramid import PyramidConfig, TableWidths, build_pyramid
from model.geometry.sampling import farthest_point_sampling

# Spec section 2: level sizes and (edges[s], self_edges[s]) shapes.
SPEC_TABLE = [
    (800, (800, 98), (800, 98)),
    (300, (300, 50), (300, 50)),
    (100, (100, 20), (100, 20)),
    (40, (40, 10), (40, 10)),
    (20, (20, 10), (20, 10)),
]


@pytest.fixture(scope="module")
def cloud() -> np.ndarray:
    rng = np.random.default_rng(0)
    return (rng.normal(size=(3000, 3)) * [1.5, 1.0, 0.3] + [0.0, 0.0, 2.5]).astype(np.float32)


def test_shapes_match_spec_table(cloud: np.ndarray) -> None:
    pyr = build_pyramid(cloud)
    assert pyr.sizes() == (3000, 800, 300, 100, 40, 20)
    assert pyr.num_levels == 6
    sizes = [3000] + [row[0] for row in SPEC_TABLE]
    for s, (size, edge_shape, self_shape) in enumerate(SPEC_TABLE):
        assert pyr.levels[s].shape == (size,) and pyr.levels[s].dtype == np.int64
        assert pyr.edges[s].shape == edge_shape and pyr.edges[s].dtype == np.int64
        assert pyr.self_edges[s].shape == self_shape and pyr.self_edges[s].dtype == np.int64
        assert 0 <= pyr.edges[s].min() and pyr.edges[s].max() < sizes[s]
        assert 0 <= pyr.self_edges[s].min() and pyr.self_edges[s].max() < sizes[s + 1]


def test_levels_are_nested_fps(cloud: np.ndarray) -> None:
    pyr = build_pyramid(cloud)
    assert np.array_equal(pyr.absolute[0], np.arange(3000))
    level_xyz = cloud
    for s in range(5):
        idx = pyr.levels[s]
        assert idx[0] == 0 and len(np.unique(idx)) == idx.shape[0]
        assert np.array_equal(idx, farthest_point_sampling(level_xyz, idx.shape[0]))
        assert np.array_equal(pyr.absolute[s + 1], pyr.absolute[s][idx])
        level_xyz = level_xyz[idx]
        assert np.array_equal(cloud[pyr.absolute[s + 1]], level_xyz)


def test_tables_are_knn_without_self(cloud: np.ndarray) -> None:
    pyr = build_pyramid(cloud)
    for s in range(5):
        below = cloud[pyr.absolute[s]].astype(np.float64)
        above = cloud[pyr.absolute[s + 1]].astype(np.float64)
        k = pyr.edges[s].shape[1]
        own_in_below = pyr.levels[s]
        assert not (pyr.edges[s] == own_in_below[:, None]).any()
        assert not (pyr.self_edges[s] == np.arange(above.shape[0])[:, None]).any()
        d_all = np.linalg.norm(above[:, None, :] - below[None, :, :], axis=2)
        kth = np.sort(d_all, axis=1)[:, k]  # index 0 is the point itself
        d_edges = np.linalg.norm(below[pyr.edges[s]] - above[:, None, :], axis=2)
        np.testing.assert_allclose(d_edges[:, -1], kth, atol=1e-9)
        assert (np.diff(d_edges, axis=1) >= 0).all()
        assert np.array_equal(pyr.self_edges[s], knn_table(above, above, k, np.arange(above.shape[0])))


def test_read_only_and_deterministic(cloud: np.ndarray) -> None:
    a, b = build_pyramid(cloud), build_pyramid(cloud.copy())
    for x, y in zip((*a.levels, *a.edges, *a.self_edges), (*b.levels, *b.edges, *b.self_edges), strict=True):
        assert np.array_equal(x, y)
        assert not x.flags.writeable


def test_repeated_points(cloud: np.ndarray) -> None:
    # 1000 distinct points repeated to 3000, as a frame short of geometry gives.
    pts = np.concatenate([cloud[:1000]] * 3)
    pyr = build_pyramid(pts)
    assert pyr.sizes() == (3000, 800, 300, 100, 40, 20)
    assert len(np.unique(pts[pyr.absolute[1]], axis=0)) == 800


def test_config_validation() -> None:
    with pytest.raises(GeometryError):
        PyramidConfig(sizes=(800, 300), knn=(98,))
    with pytest.raises(GeometryError):
        PyramidConfig(sizes=(300, 800), knn=(10, 10))
    with pytest.raises(GeometryError):
        PyramidConfig(sizes=(800, 20), knn=(98, 20))
    with pytest.raises(GeometryError, match="more than 800"):
        build_pyramid(np.zeros((800, 3)))
    small = build_pyramid(
        np.random.default_rng(1).normal(size=(50, 3)), PyramidConfig(sizes=(20, 8), knn=(6, 4))
    )
    assert small.sizes() == (50, 20, 8) and small.edges[1].shape == (8, 4)


def test_narrow_tables_are_the_full_tables_prefixes(cloud: np.ndarray) -> None:
    widths = TableWidths(edges=(16, 50, 20, 10, 10), self_edges=(16, 16, 20, 10, 10))
    repeated = np.concatenate([np.round(cloud[:1000], 2)] * 3)  # repeats and exact distance ties
    for pts in (cloud, repeated):
        full, narrow = build_pyramid(pts), build_pyramid(pts, widths=widths)
        assert narrow.sizes() == full.sizes()
        for a, b in zip((*full.levels, *full.absolute), (*narrow.levels, *narrow.absolute), strict=True):
            assert np.array_equal(a, b)
        for s in range(5):
            assert narrow.edges[s].shape == (full.sizes()[s + 1], widths.edges[s])
            assert np.array_equal(narrow.edges[s], full.edges[s][:, : widths.edges[s]])
            assert np.array_equal(narrow.self_edges[s], full.self_edges[s][:, : widths.self_edges[s]])
            assert not narrow.edges[s].flags.writeable and not narrow.self_edges[s].flags.writeable
        cut = full.narrowed(widths)
        assert all(np.array_equal(a, b) for a, b in zip(cut.edges, narrow.edges, strict=True))
        assert all(np.array_equal(a, b) for a, b in zip(cut.self_edges, narrow.self_edges, strict=True))
        assert narrow.narrowed(widths) is narrow and full.narrowed(TableWidths.full(PyramidConfig())) is full


def test_table_widths_validation(cloud: np.ndarray) -> None:
    cfg = PyramidConfig()
    assert TableWidths.full(cfg) == TableWidths(edges=cfg.knn, self_edges=cfg.knn)
    for bad in (
        TableWidths(edges=(99, 50, 20, 10, 10), self_edges=cfg.knn),  # wider than K_0
        TableWidths(edges=(0, 50, 20, 10, 10), self_edges=cfg.knn),
        TableWidths(edges=(16, 50, 20, 10), self_edges=cfg.knn),  # a level short
    ):
        with pytest.raises(GeometryError, match="widths"):
            build_pyramid(cloud, widths=bad)
