"""Open-set decision and its calibration on hand-made data with a known answer."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.registration import (
    LocalizationStatus,
    RejectionConfig,
    RejectionFeatures,
    accept_mask,
    calibrate_rejection,
    decide,
)


def test_decide_accepts_when_every_enabled_criterion_holds() -> None:
    cfg = RejectionConfig(min_rerank_score=0.5, min_inliers=8, min_fitness=0.3, max_rmse=0.03, min_agreeing=1)
    good = RejectionFeatures(
        rerank_score=0.7, global_score=0.1, inliers=20, fitness=0.8, rmse=0.01, agreeing=2
    )
    assert decide(good, cfg).status is LocalizationStatus.LOCALIZED and decide(good, cfg).localized
    bad = RejectionFeatures(rerank_score=0.4, inliers=20, fitness=0.8, rmse=0.05, agreeing=2)
    decision = decide(bad, cfg)
    assert decision.status == "NOT_LOCALIZED"
    assert decision.reasons == ("rerank_score 0.4 < 0.5", "rmse 0.05 > 0.03")


def test_missing_features_fail_enabled_criteria_only() -> None:
    scores = RejectionFeatures(rerank_score=0.9, global_score=0.8)  # no pose was estimated
    cfg = RejectionConfig(min_rerank_score=0.5)
    assert "inliers unavailable" in decide(scores, cfg).reasons
    assert decide(scores, cfg.scores_only()).localized
    assert cfg.scores_only().min_rerank_score == 0.5 and cfg.scores_only().max_rmse is None
    with pytest.raises(ValueError, match="NaN"):
        RejectionConfig(min_inliers=float("nan"))


def test_accept_mask_matches_decide_row_by_row() -> None:
    rng = np.random.default_rng(0)
    feats = RejectionFeatures(
        rerank_score=rng.random(50),
        inliers=rng.integers(0, 30, 50).astype(float),
        fitness=rng.random(50),
        rmse=rng.random(50) * 0.05,
    )
    cfg = RejectionConfig(min_rerank_score=0.3)
    mask = accept_mask(feats, cfg)
    for i in range(50):
        one = RejectionFeatures(
            **{
                k: float(np.asarray(getattr(feats, k))[i])
                if np.ndim(getattr(feats, k))
                else getattr(feats, k)
                for k in ("rerank_score", "inliers", "fitness", "rmse")
            }
        )
        assert decide(one, cfg).localized == mask[i]


def _uniform(rng, low, high, n):
    return rng.uniform(low, high, size=n)


def test_calibration_finds_the_one_separating_threshold() -> None:
    rng = np.random.default_rng(1)
    n = 200
    in_map = RejectionFeatures(
        rerank_score=rng.random(n),
        global_score=rng.random(n),
        inliers=rng.integers(15, 61, n).astype(float),
        fitness=rng.random(n),
        rmse=rng.random(n) * 0.05,
        agreeing=rng.integers(0, 3, n).astype(float),
    )
    out = RejectionFeatures(
        rerank_score=rng.random(n),
        global_score=rng.random(n),
        inliers=rng.integers(3, 13, n).astype(float),
        fitness=rng.random(n),
        rmse=rng.random(n) * 0.05,
        agreeing=rng.integers(0, 3, n).astype(float),
    )
    cal = calibrate_rejection(in_map, out, target_precision=0.95)
    assert cal.precision == 1.0 and cal.recall == 1.0 and cal.feasible
    assert 12 < cal.config.min_inliers <= 15
    assert (
        cal.config.min_rerank_score is None and cal.config.max_rmse is None and cal.config.min_fitness is None
    )
    assert cal.out_of_map_rejected == 1.0 and cal.in_map_localized == 1.0


def test_calibration_combines_two_criteria_when_each_alone_fails() -> None:
    rng = np.random.default_rng(2)
    n = 150
    in_map = RejectionFeatures(rerank_score=_uniform(rng, 0.6, 1.0, n), inliers=_uniform(rng, 20, 60, n))
    # Out-of-map queries of two kinds: confident retrieval but no geometry, or geometry but weak scores.
    out = RejectionFeatures(
        rerank_score=np.r_[_uniform(rng, 0.6, 1.0, n), _uniform(rng, 0.0, 0.4, n)],
        inliers=np.r_[_uniform(rng, 2, 10, n), _uniform(rng, 20, 60, n)],
    )
    cal = calibrate_rejection(in_map, out, features=("rerank_score", "inliers"), target_precision=0.99)
    assert cal.precision == 1.0 and cal.recall == 1.0
    assert 0.4 < cal.config.min_rerank_score < 0.6 and 10 < cal.config.min_inliers < 20


def test_calibration_matches_the_brute_force_optimum_on_overlapping_scores() -> None:
    rng = np.random.default_rng(3)
    pos = rng.normal(1.0, 0.5, 300)
    neg = rng.normal(-0.5, 0.5, 300)
    target = 0.95
    best_recall = 0.0
    for t in np.r_[pos, neg]:
        tp, fp = (pos >= t).sum(), (neg >= t).sum()
        if tp and tp / (tp + fp) >= target:
            best_recall = max(best_recall, tp / len(pos))
    cal = calibrate_rejection(
        RejectionFeatures(rerank_score=pos),
        RejectionFeatures(rerank_score=neg),
        features=("rerank_score",),
        target_precision=target,
    )
    assert cal.recall == pytest.approx(best_recall)
    assert cal.precision >= target
    accepted = accept_mask(RejectionFeatures(rerank_score=np.r_[pos, neg]), cal.config)
    assert accepted[:300].mean() == pytest.approx(cal.recall)


def test_wrong_in_map_answers_count_against_precision() -> None:
    rng = np.random.default_rng(4)
    n = 200
    fitness = np.r_[_uniform(rng, 0.5, 1.0, n), _uniform(rng, 0.0, 0.3, n)]
    correct = np.r_[np.ones(n, dtype=bool), np.zeros(n, dtype=bool)]
    in_map = RejectionFeatures(fitness=fitness, inliers=_uniform(rng, 10, 50, 2 * n))
    out = RejectionFeatures(fitness=_uniform(rng, 0.0, 0.3, n), inliers=_uniform(rng, 10, 50, n))
    cal = calibrate_rejection(in_map, out, in_map_correct=correct, features=("inliers", "fitness"))
    assert 0.3 < cal.config.min_fitness < 0.5
    assert cal.precision == 1.0 and cal.recall == pytest.approx(0.5)  # half the in-map answers were wrong
    assert cal.counts["false_positive"] == 0 and cal.in_map_localized == pytest.approx(0.5)


def test_an_unreachable_target_is_reported_as_infeasible() -> None:
    same = RejectionFeatures(rerank_score=np.linspace(0, 1, 50))
    cal = calibrate_rejection(same, same, features=("rerank_score",), target_precision=0.95)
    assert not cal.feasible and cal.precision < 0.95
