"""Pose confidence: the documented prior values, monotonicity, and calibration by logistic regression."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.registration import ConfidenceConfig, fit_confidence, pose_confidence
from model.geometry.registration.confidence import confidence_features, confidence_from_features


def test_the_prior_gives_the_documented_values() -> None:
    assert pose_confidence(12, 48, 0.5, 0.015) == pytest.approx(0.5, abs=0.02)
    assert pose_confidence(30, 60, 0.8, 0.010) == pytest.approx(0.98, abs=0.01)
    assert pose_confidence(6, 60, 0.2, 0.030) < 0.02


def test_more_evidence_never_lowers_the_confidence() -> None:
    base = dict(inliers=12, correspondences=60, fitness=0.5, rmse=0.02)
    ref = pose_confidence(**base)
    assert pose_confidence(**{**base, "inliers": 20}) > ref
    assert pose_confidence(**{**base, "fitness": 0.7}) > ref
    assert pose_confidence(**{**base, "rmse": 0.01}) > ref
    assert pose_confidence(**{**base, "correspondences": 30}) > ref
    # A missing or huge rmse counts as the worst, not as a crash.
    assert pose_confidence(**{**base, "rmse": float("inf")}) == pytest.approx(
        pose_confidence(**{**base, "rmse": 1.0})
    )
    assert 0.0 <= pose_confidence(1, 0, 0.0, float("nan")) <= 1.0


def test_fit_recovers_a_known_logistic_model() -> None:
    rng = np.random.default_rng(0)
    n = 4000
    inliers = rng.integers(3, 80, size=n)
    feats = confidence_features(
        inliers, inliers + rng.integers(0, 80, size=n), rng.random(n), rng.random(n) * 0.06, 0.05
    )
    truth = ConfidenceConfig(bias=-4.0, w_inliers=1.0, w_inlier_ratio=1.5, w_fitness=3.0, w_rmse=-2.0)
    labels = rng.random(n) < confidence_from_features(feats, truth)
    fitted = fit_confidence(feats, labels, l2=0.0)
    np.testing.assert_allclose(fitted.weights, truth.weights, atol=0.6)
    assert fitted.bias == pytest.approx(truth.bias, abs=0.8)
    # Calibrated: the mean predicted confidence matches the share of correct estimates.
    assert confidence_from_features(feats, fitted).mean() == pytest.approx(labels.mean(), abs=0.01)


def test_fit_rejects_one_sided_labels() -> None:
    with pytest.raises(ValueError, match="both"):
        fit_confidence(np.zeros((5, 4)), np.ones(5, dtype=bool))
