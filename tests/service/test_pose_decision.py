"""The LOCALIZED decision: a pose decides by the calibrated geometric criteria, no pose by the score."""

from __future__ import annotations

import numpy as np

from model.geometry.registration import RejectionConfig
from service.pose_step import PoseOutcome, PoseStep

STEP = PoseStep(rejection=RejectionConfig(min_inliers=5.5, min_fitness=0.6, max_rmse=None))
IDENTITY = tuple(np.eye(4).ravel().tolist())


def _pose(inliers: int, fitness: float) -> PoseOutcome:
    return PoseOutcome(IDENTITY, 0.9, inliers, fitness, 0.01, 1, "f0", None)


def _decide(score: float, pose: PoseOutcome | None) -> tuple[bool, tuple[str, ...]]:
    return STEP.decide(score=score, global_score=0.9, reranked=True, score_threshold=0.5, pose=pose)


def test_a_good_pose_localizes_whatever_the_rerank_score() -> None:
    assert _decide(0.38, _pose(inliers=12, fitness=0.8))[0]


def test_a_weak_or_missing_pose_does_not_localize_even_with_a_high_score() -> None:
    localized, reasons = _decide(0.99, _pose(inliers=3, fitness=0.8))
    assert not localized and any("inlier" in r for r in reasons)
    assert not _decide(0.99, _pose(inliers=12, fitness=0.2))[0]
    failed = PoseOutcome(None, 0.0, 0, 0.0, float("nan"), 0, None, "too few centre matches")
    localized, reasons = _decide(0.99, failed)
    assert not localized and reasons[0].startswith("no pose")


def test_without_a_pose_the_score_threshold_decides() -> None:
    assert _decide(0.6, None)[0]
    assert not _decide(0.4, None)[0]
