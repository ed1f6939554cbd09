"""Seeded RANSAC on 3D-3D pairs: exact recovery among outliers, early termination, determinism, failures."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.registration import (
    DegenerateRegistrationError,
    InvalidRegistrationInputError,
    RansacConfig,
    ransac,
)
from model.geometry.registration.ransac import required_iterations, sample_triplets
from model.geometry.registration.rigid import pose_error, transform_points
from model.geometry.registration.synthetic import random_motion


def _pairs(n: int, outlier_ratio: float, seed: int, noise: float = 0.0):
    """query [n x 3], candidate [n x 3] (= truth(query) for inliers, elsewhere in the room), truth, inlier."""
    rng = np.random.default_rng(seed)
    truth = random_motion(40.0, 0.5, rng)
    query = rng.uniform([-2, -1, 0.5], [2, 1, 4], size=(n, 3))
    cand = transform_points(truth, query) + rng.normal(scale=noise, size=(n, 3))
    inlier = np.ones(n, dtype=bool)
    wrong = rng.choice(n, size=round(outlier_ratio * n), replace=False)
    inlier[wrong] = False
    cand[wrong] = rng.uniform([-2, -1, 0.5], [2, 1, 4], size=(len(wrong), 3))
    return query, cand, truth, inlier


@pytest.mark.parametrize("outlier_ratio", [0.0, 0.5, 0.8])
def test_recovers_the_motion_and_the_inliers_among_outliers(outlier_ratio: float) -> None:
    query, cand, truth, inlier = _pairs(100, outlier_ratio, seed=0)
    result = ransac(query, cand, RansacConfig(inlier_threshold=0.02))
    t_err, r_err = pose_error(result.transform, truth)
    assert t_err < 1e-6 and r_err < 1e-5
    np.testing.assert_array_equal(result.inlier_mask, inlier)
    assert result.num_inliers == inlier.sum() and result.rmse < 1e-6


def test_early_termination_draws_fewer_hypotheses_on_clean_data() -> None:
    cfg = RansacConfig(inlier_threshold=0.02, max_iterations=5000, chunk=32)
    clean = ransac(*_pairs(100, 0.0, seed=1)[:2], cfg)
    dirty = ransac(*_pairs(100, 0.7, seed=1)[:2], cfg)
    assert clean.iterations == 32  # the first chunk already proves an all-inlier draw
    assert clean.iterations < dirty.iterations < cfg.max_iterations


def test_noisy_pairs_give_a_bounded_error() -> None:
    query, cand, truth, _ = _pairs(100, 0.5, seed=2, noise=0.01)
    result = ransac(query, cand, RansacConfig(inlier_threshold=0.05))
    t_err, r_err = pose_error(result.transform, truth)
    # 50 inliers with 1 cm noise over a ~4 m spread: a least-squares fit is good to a few mm / tenths of a degree.
    assert t_err < 0.01 and r_err < 0.5


def test_same_seed_same_result_and_seeds_differ_in_sampling() -> None:
    query, cand, _, _ = _pairs(60, 0.6, seed=3)
    a = ransac(query, cand, RansacConfig(seed=7))
    b = ransac(query, cand, RansacConfig(seed=7))
    np.testing.assert_array_equal(a.transform, b.transform)
    assert a.iterations == b.iterations
    draws = [sample_triplets(np.random.default_rng(s), 60, 5) for s in (1, 2)]
    assert not np.array_equal(*draws)


def test_triplets_are_distinct_and_cover_all_indices() -> None:
    idx = sample_triplets(np.random.default_rng(0), 5, 20000)
    assert ((idx[:, 0] != idx[:, 1]) & (idx[:, 1] != idx[:, 2]) & (idx[:, 0] != idx[:, 2])).all()
    counts = np.bincount(idx.ravel(), minlength=5) / idx.size
    np.testing.assert_allclose(counts, 0.2, atol=0.01)
    assert (
        sorted(map(tuple, np.sort(sample_triplets(np.random.default_rng(0), 3, 10), axis=1)))
        == [(0, 1, 2)] * 10
    )


def test_required_iterations_follows_the_standard_bound() -> None:
    assert required_iterations(0.5, 0.999) == pytest.approx(np.log(0.001) / np.log(1 - 0.125))
    assert required_iterations(1.0, 0.99) == 1.0
    assert required_iterations(0.0, 0.99) == np.inf


def test_degenerate_inputs_raise_typed_errors() -> None:
    with pytest.raises(DegenerateRegistrationError, match="at least 3"):
        ransac(np.zeros((2, 3)), np.zeros((2, 3)))
    line = np.outer(np.arange(10.0), [1.0, 2.0, 0.5])
    with pytest.raises(DegenerateRegistrationError, match="collinear"):
        ransac(line, line + 1.0)
    rng = np.random.default_rng(4)
    with pytest.raises(DegenerateRegistrationError):
        # Independent random points: no triple keeps its side lengths, so no consensus.
        ransac(
            rng.random((30, 3)) * 5,
            rng.random((30, 3)) * 5,
            RansacConfig(inlier_threshold=0.001, min_inliers=4),
        )
    bad = rng.random((10, 3))
    bad[3] = np.nan
    with pytest.raises(InvalidRegistrationInputError, match="NaN"):
        ransac(bad, rng.random((10, 3)))
