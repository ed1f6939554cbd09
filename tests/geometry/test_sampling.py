"""Farthest point sampling against a brute-force reference (mmcv furthest_point_sample semantics)."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.errors import GeometryError
from model.geometry.sampling import farthest_point_sampling


def _reference_fps(xyz: np.ndarray, n: int) -> np.ndarray:
    """The textbook loop: start at 0, running minimum of squared distances, first argmax."""
    xyz = xyz.astype(np.float64)
    chosen = [0]
    min_d = np.full(xyz.shape[0], np.inf)
    for _ in range(n - 1):
        min_d = np.minimum(min_d, ((xyz - xyz[chosen[-1]]) ** 2).sum(axis=1))
        chosen.append(int(np.argmax(min_d)))
    return np.array(chosen)


@pytest.mark.parametrize(("total", "n"), [(3000, 800), (800, 300), (100, 40), (20, 20)])
def test_matches_reference(total: int, n: int) -> None:
    rng = np.random.default_rng(total)
    xyz = (rng.normal(size=(total, 3)) * [2.0, 1.0, 0.5] + [0.0, 0.0, 3.0]).astype(np.float32)
    idx = farthest_point_sampling(xyz, n)
    assert idx.dtype == np.int64 and idx.shape == (n,)
    assert idx[0] == 0
    assert len(np.unique(idx)) == n
    assert np.array_equal(idx, _reference_fps(xyz, n))


def test_picks_extremes_of_a_line() -> None:
    xyz = np.zeros((11, 3))
    xyz[:, 0] = np.arange(11)
    assert farthest_point_sampling(xyz, 3).tolist() == [0, 10, 5]


def test_bad_counts() -> None:
    xyz = np.zeros((5, 3))
    with pytest.raises(GeometryError):
        farthest_point_sampling(xyz, 6)
    with pytest.raises(GeometryError):
        farthest_point_sampling(xyz, 0)
    with pytest.raises(GeometryError):
        farthest_point_sampling(np.zeros((5, 6)), 2)
